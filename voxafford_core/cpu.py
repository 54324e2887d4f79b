"""What this CPU offers for inference, and the LLM precision chosen from it.

bf16 matrix products are fast only where the CPU has the instructions for them (AVX512-BF16 or
AMX-BF16) and torch's kernels can use them (``torch.backends.cpu.get_cpu_capability()`` at
least ``AVX512``); elsewhere they are emulated and several times slower than float32. The
choice is made from what the CPU and torch report at load time, never assumed, and can be
forced with the ``VOXAFFORD_LLM_PRECISION`` environment variable or the predictor's
``llm_precision`` argument.
"""

from __future__ import annotations

import os
import platform
import shutil
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

#: The LLM precisions the predictor knows. ``plain``: the Hugging Face modules as trained
#: (LoRA unmerged, in the model's dtype); ``float32`` / ``bfloat16``: the fused inference
#: decoder in that dtype; ``auto``: :func:`choose_llm_precision`.
LLM_PRECISIONS = ("auto", "plain", "float32", "bfloat16")
PRECISION_ENV = "VOXAFFORD_LLM_PRECISION"
#: ``1`` / ``0``: compile the fused decoder's layers (``torch.compile``) or not, where the
#: predictor's ``llm_compile`` argument is not given.
COMPILE_ENV = "VOXAFFORD_LLM_COMPILE"
_TRUE, _FALSE = ("1", "true", "yes", "on"), ("", "0", "false", "no", "off")

#: /proc/cpuinfo flags that matter for reduced-precision matrix products.
RELEVANT_FLAGS = (
    "avx2",
    "fma",
    "avx512f",
    "avx512_vnni",
    "avx512_bf16",
    "amx_tile",
    "amx_bf16",
    "amx_int8",
)


@dataclass(frozen=True)
class CpuInfo:
    """``model_name``, the :data:`RELEVANT_FLAGS` present, and torch's CPU capability string."""

    model_name: str
    flags: frozenset[str] = field(default_factory=frozenset)
    torch_capability: str = ""

    @property
    def fast_bf16(self) -> bool:
        """Whether bf16 matrix products run in hardware (AVX512-BF16 or AMX-BF16) through
        torch's AVX512 kernels."""
        hw = "avx512_bf16" in self.flags or "amx_bf16" in self.flags
        return hw and self.torch_capability.upper().startswith("AVX512")

    def as_dict(self) -> dict[str, object]:
        """JSON-friendly: model name, torch capability and each relevant flag as a bool."""
        return {
            "cpu": self.model_name,
            "torch_cpu_capability": self.torch_capability,
            **{f: f in self.flags for f in RELEVANT_FLAGS},
        }


def parse_cpuinfo(text: str) -> tuple[str, frozenset[str]]:
    """Model name and relevant flags from the text of ``/proc/cpuinfo`` (first processor)."""
    name, flags = "", frozenset()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and not name:
            name = value.strip()
        elif key == "flags" and not flags:
            flags = frozenset(value.split()) & frozenset(RELEVANT_FLAGS)
        if name and flags:
            break
    return name, flags


@lru_cache(maxsize=1)
def cpu_info() -> CpuInfo:
    """This machine's :class:`CpuInfo` (``/proc/cpuinfo`` where it exists)."""
    import torch

    name, flags = "", frozenset()
    path = Path("/proc/cpuinfo")
    if path.is_file():
        name, flags = parse_cpuinfo(path.read_text(errors="replace"))
    try:
        capability = str(torch.backends.cpu.get_cpu_capability())
    except (AttributeError, RuntimeError):
        capability = ""
    return CpuInfo(
        model_name=name or platform.processor() or "unknown",
        flags=flags,
        torch_capability=capability,
    )


def choose_llm_precision(info: CpuInfo | None = None) -> str:
    """``'bfloat16'`` where bf16 runs in hardware, else ``'float32'``."""
    info = info or cpu_info()
    return "bfloat16" if info.fast_bf16 else "float32"


def resolve_llm_precision(requested: str | None = None, info: CpuInfo | None = None) -> str:
    """The precision to use: ``requested``, else ``$VOXAFFORD_LLM_PRECISION``, else ``auto``;
    ``auto`` becomes :func:`choose_llm_precision`.

    Raises:
        ValueError: the request (or the environment variable) is not one of
            :data:`LLM_PRECISIONS`.
    """
    source = "llm_precision"
    if requested is None:
        requested = os.environ.get(PRECISION_ENV, "").strip() or "auto"
        source = PRECISION_ENV
    value = str(requested).strip().lower()
    if value not in LLM_PRECISIONS:
        raise ValueError(f"{source} must be one of {', '.join(LLM_PRECISIONS)}; got {requested!r}")
    return choose_llm_precision(info) if value == "auto" else value


def resolve_llm_compile(requested: bool | None = None) -> bool:
    """Whether to compile the fused decoder's layers: ``requested``, else
    ``$VOXAFFORD_LLM_COMPILE`` (``1`` / ``0``; unset: no).

    Raises:
        ValueError: the environment variable is neither a yes nor a no.
    """
    if requested is not None:
        return bool(requested)
    value = os.environ.get(COMPILE_ENV, "").strip().lower()
    if value not in _TRUE + _FALSE:
        raise ValueError(f"{COMPILE_ENV} must be 1 or 0, got {value!r}")
    return value in _TRUE


def compiler_missing() -> str:
    """Why ``torch.compile`` cannot build CPU kernels here (``''``: it can): it needs a C++
    compiler on the PATH (``make setup`` installs g++)."""
    if shutil.which("g++") or shutil.which("c++") or shutil.which("clang++"):
        return ""
    return "no C++ compiler (g++, c++ or clang++) on the PATH"
