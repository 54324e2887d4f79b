"""Pick benchmark: the paper's real-robot protocol (Table 8) in simulation, judged strictly.

Three sets of scenes, each run through the whole pipeline: rendered depth from three cameras ->
affordance_node (perception + the model) -> grasp_node (plan, execute) -> sim_node's ground
truth.

- ``--set paper``: the paper's five objects (cup with handle, cup without handle, fruit, ladle,
  pan), new random instances at random poses. The paper's real robot: 33 of 50.
- ``--set real``: real meshes with labelled regions (the held-out real meshes'
  region definitions, ``voxafford_core/data/heldout/real/regions``; pybullet_data's mug when
  none is there), at random poses; a mesh whose region is wider than the Panda's stroke allows
  is scaled down, and the table says by how much.
- ``--set clutter``: the target among one to three other objects; the query names the target.

Each trial's query is drawn from everyday phrasings (``bench/pick_queries.json``: imperative,
polite, question, indirect; the families take turns), or with ``--phrasing fixed`` the one
query per object of earlier runs ("grasp the mug by its handle"). A trial is a **strict**
success when the target is held and lifted with both fingers on the region its query affords
(the cup by its body, the fruit anywhere, handles by the handle), judged from where the fingers
touch the object in the simulator (:func:`sim.world.judge_grasp`); **lenient** counts any lift of
the target. ``--ground-truth`` replaces the model's masks with sim_node's true ones, which
measures the robot side alone.

    make bench-pick BENCH_ARGS="--trials 2"
    python bench/pick.py --set real --trials 3 --ground-truth
    python bench/pick.py --set clutter --objects mug fruit --trials 5

Prints a table per object and per phrasing family (strict and lenient side by side) and, as
its last line, JSON ``{"set", "strict", "lenient", "trials", "per_object", "per_family"}``
(``successes`` is ``strict``); every trial is in ``OUT/results.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from sim.mesh_objects import real_mesh_targets
from voxafford_ros.demo import OBJECT_QUERIES, model_params
from voxafford_ros.supervisor import SimPickSession

QUERIES_FILE = Path(__file__).resolve().parent / "pick_queries.json"
PAPER = {"mug": 8, "cup": 5, "fruit": 6, "ladle": 5, "pan": 9}
LONG = frozenset({"pan", "ladle"})


def load_queries(path: Path = QUERIES_FILE) -> dict:
    """``{"families": [...], "objects": {name: {family: [phrasing, ...]}}}``."""
    data = json.loads(path.read_text())
    for name, families in data["objects"].items():
        missing = [f for f in data["families"] if not families.get(f)]
        if missing:
            raise ValueError(f"{path}: {name} has no phrasings for {missing}")
    return data


def phrasings_for(queries: dict, name: str, handle: bool) -> dict[str, list[str]]:
    """The phrasings by family for an object called ``name`` (its own, else the generic
    handle / body ones with ``{object}`` filled in)."""
    objects = queries["objects"]
    if name in objects:
        return objects[name]
    generic = objects["_handle" if handle else "_body"]
    return {f: [q.replace("{object}", name) for q in qs] for f, qs in generic.items()}


def draw_query(queries: dict, name: str, handle: bool, turn: int, seed: int) -> tuple[str, str]:
    """The ``(family, query)`` of a trial: the families take turns (``turn``: the trial's number
    plus the object's, so that one trial per object still covers every family), the phrasing
    within the family is drawn with ``seed``."""
    families = queries["families"]
    family = families[turn % len(families)]
    options = phrasings_for(queries, name, handle)[family]
    return family, options[int(np.random.default_rng(seed).integers(len(options)))]


# --- the scenes of each set ------------------------------------------------------------------


def clutter_for(target: str, seed: int) -> list[str]:
    """One to three other objects for a clutter scene around ``target`` (seeded): distinct
    categories, at most one long-handled one (a pan or a ladle) in the scene."""
    rng = np.random.default_rng(seed)
    count = int(rng.integers(1, 4))
    others = [c for c in PAPER if c != target]
    rng.shuffle(others)
    chosen: list[str] = []
    long_used = target in LONG
    for c in others:
        if c in LONG:
            if long_used:
                continue
            long_used = True
        chosen.append(c)
        if len(chosen) == count:
            break
    return chosen


# --- the run ---------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--set", dest="scene_set", default="paper", choices=("paper", "real", "clutter")
    )
    parser.add_argument(
        "--objects",
        nargs="+",
        default=None,
        help="paper / clutter: categories (default all five); real: mesh names (default all)",
    )
    parser.add_argument("--trials", type=int, default=10, help="trials per object")
    parser.add_argument("--phrasing", default="natural", choices=("natural", "fixed"))
    parser.add_argument(
        "--object-name",
        action="store_true",
        help="also pass the target's name as the pick's object_name (default: the query alone)",
    )
    parser.add_argument("--checkpoint", default="", help="default: the shipped model")
    parser.add_argument("--seed", type=int, default=100, help="first trial's seed")
    parser.add_argument("--out", default="build/bench_pick")
    parser.add_argument("--camera-scale", type=float, default=0.5)
    parser.add_argument(
        "--ground-truth",
        action="store_true",
        help="masks from the simulator's ground truth instead of the model (the robot side alone)",
    )
    parser.add_argument(
        "--grasp-param",
        action="append",
        default=[],
        metavar="NAME:=VALUE",
        help="a grasp_node parameter, e.g. planner.candidates.weight_object_center:=1.0",
    )
    args = parser.parse_args(argv)
    queries = load_queries()

    # What each object of the set is: its name in queries, whether it is taken by a handle,
    # and the reset fields that place it.
    if args.scene_set == "real":
        try:
            targets = real_mesh_targets(args.objects or None)
        except ValueError as exc:
            raise SystemExit(str(exc)) from exc
        if not targets:
            raise SystemExit("no real mesh to run")
    else:
        objects = args.objects or list(PAPER)
        bad = sorted(set(objects) - set(PAPER))
        if bad:
            raise SystemExit(f"unknown objects {bad}; choose from {list(PAPER)}")
        targets = [
            {
                "name": o,
                "query_name": o,
                "handle": o in ("mug", "ladle", "pan"),
                "reset": {"object": o},
                "note": "",
            }
            for o in objects
        ]

    out = Path(args.out).resolve()
    results: dict[str, list[dict]] = {t["name"]: [] for t in targets}
    session = SimPickSession(
        out,
        object="mug",
        seed=args.seed,
        model=model_params(args.checkpoint),
        camera_scale=args.camera_scale,
        grasp_params=tuple(args.grasp_param),
        detect_service=(
            "/sim_node/ground_truth_affordance"
            if args.ground_truth
            else "/affordance_node/detect_affordance"
        ),
    )
    try:
        for k, target in enumerate(targets):
            name = target["name"]
            for trial in range(args.trials):
                seed = args.seed + trial
                if args.phrasing == "fixed":
                    family = "fixed"
                    query = OBJECT_QUERIES.get(name) or f"grasp the {target['query_name']}"
                else:
                    family, query = draw_query(
                        queries, target["query_name"], target["handle"], trial + k, seed
                    )
                fields = dict(target["reset"])
                clutter: list[str] = []
                if args.scene_set == "clutter":
                    clutter = clutter_for(name, seed)
                    fields["clutter"] = clutter
                reply = session.reset(seed=seed, timeout_s=300.0, **fields)
                if not reply.success and clutter:  # no room for that many: one fewer
                    clutter = clutter[:-1]
                    fields["clutter"] = clutter
                    reply = session.reset(seed=seed, timeout_s=300.0, **fields)
                if not reply.success:
                    raise RuntimeError(reply.message)
                # The first detection also waits for the model to load (minutes on a busy CPU).
                first = k == 0 and trial == 0
                if not session.wait_for_clouds(timeout_s=600.0 if first else 60.0):
                    print("note: no detection answered with fresh clouds; trying anyway")
                t0 = time.monotonic()
                answer = session.pick(query, target["query_name"] if args.object_name else "")
                truth = session.fresh_truth()
                strict = bool(answer.success and truth.get("strict"))
                lenient = bool(answer.success and truth.get("lenient"))
                others_lifted = [
                    o["name"]
                    for o in truth.get("objects", [])[1:]
                    if o.get("lifted") and o.get("held")
                ]
                message = answer.message
                if lenient and not strict:
                    fa, fb = truth.get("fingers_on_region", [0.0, 0.0])
                    message = (
                        f"lifted, but not by the region: {fa:.0%} and {fb:.0%} of each finger's "
                        f"contact on it ({answer.message})"
                    )
                elif others_lifted:
                    message = f"lifted the wrong object ({', '.join(others_lifted)})"
                results[name].append(
                    {
                        "seed": seed,
                        "family": family,
                        "query": query,
                        "clutter": clutter,
                        "strict": strict,
                        "lenient": lenient,
                        "wrong_object": bool(others_lifted),
                        "fingers_on_region": truth.get("fingers_on_region"),
                        "stage": answer.stage,
                        "message": message,
                        "seconds": round(time.monotonic() - t0, 1),
                    }
                )
                print(
                    f"{name:16s} trial {trial:2d} (seed {seed}): "
                    f"{'ok  ' if strict else ('LIFT' if lenient else 'FAIL')} "
                    f"[{family}] '{query}'"
                    + (f" among {', '.join(clutter)}" if clutter else "")
                    + f": {message[:80]}",
                    flush=True,
                )
    finally:
        session.close()

    summary = summarise(results, targets, args)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    print(json.dumps(summary))
    return 0


def summarise(results: dict[str, list[dict]], targets: list[dict], args) -> dict:
    """Print the per-object and per-family tables; return the JSON summary."""
    notes = {t["name"]: t["note"] for t in targets}
    paper = args.scene_set == "paper"
    mode = "true masks" if args.ground_truth else "model"
    print(f"\n{args.scene_set} set, {mode}, {args.phrasing} phrasings")
    print(
        f"{'object':16s} {'strict':>8s} {'lenient':>8s} "
        + (f"{'paper (real robot)':>19s} " if paper else "")
        + f"{'wrong obj':>9s} {'median s':>9s}  note"
    )
    per_object = {}
    for name, rows in results.items():
        n = len(rows)
        s, le = sum(r["strict"] for r in rows), sum(r["lenient"] for r in rows)
        wrong = sum(r["wrong_object"] for r in rows)
        per_object[name] = {"strict": s, "lenient": le, "trials": n, "wrong_object": wrong}
        median = statistics.median(r["seconds"] for r in rows) if rows else 0.0
        print(
            f"{name:16s} {s:>4d}/{n:<3d} {le:>4d}/{n:<3d} "
            + (f"{PAPER.get(name, 0):>15d}/10 " if paper else "")
            + f"{wrong:>9d} {median:9.1f}  {notes.get(name, '')}"
        )
    per_family: dict[str, dict] = {}
    for rows in results.values():
        for r in rows:
            f = per_family.setdefault(r["family"], {"strict": 0, "lenient": 0, "trials": 0})
            f["strict"] += r["strict"]
            f["lenient"] += r["lenient"]
            f["trials"] += 1
    print(f"\n{'family':16s} {'strict':>8s} {'lenient':>8s}")
    for family, f in per_family.items():
        print(
            f"{family:16s} {f['strict']:>4d}/{f['trials']:<3d} {f['lenient']:>4d}/{f['trials']:<3d}"
        )
    strict = sum(v["strict"] for v in per_object.values())
    lenient = sum(v["lenient"] for v in per_object.values())
    trials = sum(v["trials"] for v in per_object.values())
    print(
        f"{'total':16s} {strict:>4d}/{trials:<3d} {lenient:>4d}/{trials:<3d}"
        + (f" (paper's real robot: {sum(PAPER[o] for o in results if o in PAPER)}/"
           f"{10 * len(results)})" if paper else "")
    )  # fmt: skip
    return {
        "set": args.scene_set,
        "ground_truth": bool(args.ground_truth),
        "phrasing": args.phrasing,
        "strict": strict,
        "lenient": lenient,
        "successes": strict,
        "trials": trials,
        "per_object": per_object,
        "per_family": per_family,
    }


if __name__ == "__main__":
    sys.exit(main())
