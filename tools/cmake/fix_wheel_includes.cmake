# Injected with -DCMAKE_PROJECT_INCLUDE=... when voxafford_interfaces is built against the
# ros-jazzy-* PyPI wheels (see Makefile). The wheels' exported CMake targets carry the include
# directories of the image they were built in (/opt/python/cpXY-cpXY/...), which do not exist on a
# user's machine, so CMake's generate step fails with "includes non-existent path". At the end of
# configure we point those entries at this interpreter's Python and NumPy include directories.
# A colcon build in a normal ROS 2 install does not need (or use) this file.

function(voxafford_fix_wheel_include_dirs)
  find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
  set(_replacement ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})
  get_property(_targets DIRECTORY "${CMAKE_SOURCE_DIR}" PROPERTY IMPORTED_TARGETS)
  foreach(_target IN LISTS _targets)
    get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _dirs)
      continue()
    endif()
    set(_fixed "")
    set(_changed FALSE)
    foreach(_dir IN LISTS _dirs)
      if(_dir MATCHES "^/opt/python/" AND NOT EXISTS "${_dir}")
        set(_changed TRUE)
      else()
        list(APPEND _fixed "${_dir}")
      endif()
    endforeach()
    if(_changed)
      list(APPEND _fixed ${_replacement})
      list(REMOVE_DUPLICATES _fixed)
      set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_fixed}")
    endif()
  endforeach()
endfunction()

cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL voxafford_fix_wheel_include_dirs)
