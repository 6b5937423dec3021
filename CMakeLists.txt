cmake_minimum_required(VERSION 3.18)
project(keypose LANGUAGES CXX)

option(KEYPOSE_BUILD_PYTHON "Build the Python module keypose._core" OFF)
option(KEYPOSE_BUILD_TESTS "Build the C++ doctest suites" OFF)
option(KEYPOSE_BUILD_BENCHMARKS "Build the C++ benchmarks" OFF)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release)
endif()

# Wires a subsystem's library into the Python module, the doctest binary (one ctest entry per
# suite) and the benchmarks, each when its option is on.
function(keypose_attach library)
  cmake_parse_arguments(ARG "" "BINDING;SUITE;TEST" "BENCHMARKS" ${ARGN})
  if(KEYPOSE_BUILD_PYTHON AND ARG_BINDING)
    target_sources(_core PRIVATE ${ARG_BINDING})
    target_link_libraries(_core PRIVATE ${library})
  endif()
  if(KEYPOSE_BUILD_TESTS AND ARG_TEST)
    target_sources(keypose_tests PRIVATE ${ARG_TEST})
    target_link_libraries(keypose_tests PRIVATE ${library})
    add_test(NAME ${ARG_SUITE} COMMAND keypose_tests --test-suite=${ARG_SUITE})
  endif()
  if(KEYPOSE_BUILD_BENCHMARKS)
    foreach(bench ${ARG_BENCHMARKS})
      get_filename_component(name ${bench} NAME_WE)
      add_executable(${name} ${bench})
      target_link_libraries(${name} PRIVATE ${library})
    endforeach()
  endif()
endfunction()

# A missing system library stops the build with the Debian package that provides it:
# keypose_require(<package> <what> <Debian packages> [find_package arguments...]).
macro(keypose_require package what debian)
  find_package(${package} ${ARGN} QUIET)
  if(NOT ${package}_FOUND)
    message(FATAL_ERROR "${what} not found: install the Debian package ${debian} "
                        "(apt-get install ${debian}).")
  endif()
endmacro()

keypose_require(Eigen3 "Eigen 3.4" libeigen3-dev 3.4 NO_MODULE)
keypose_require(ZLIB "zlib" zlib1g-dev)
keypose_require(OpenMP "OpenMP for C++" "g++ libgomp1" COMPONENTS CXX)

# The core: plain C++17, no Python. One source file per subsystem.
add_library(keypose_core STATIC
  cpp/src/segment.cpp
  cpp/src/gripper.cpp
  cpp/src/events.cpp
  cpp/src/authors.cpp
  cpp/src/keypose.cpp
  cpp/src/label.cpp
  cpp/src/align.cpp
  cpp/src/select.cpp
)
target_include_directories(keypose_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/cpp/include)
target_link_libraries(keypose_core PUBLIC Eigen3::Eigen OpenMP::OpenMP_CXX)
target_compile_options(keypose_core PRIVATE
  $<$<CXX_COMPILER_ID:GNU,Clang>:-Wall -Wextra -Wpedantic>)

if(KEYPOSE_BUILD_PYTHON)
  find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)
  find_package(pybind11 CONFIG REQUIRED)
  pybind11_add_module(_core MODULE
    bindings/module.cpp
    bindings/common.cpp
    bindings/segment.cpp
    bindings/keypose.cpp
    bindings/label.cpp
    bindings/select.cpp
  )
  target_link_libraries(_core PRIVATE keypose_core)
  install(TARGETS _core DESTINATION keypose)
endif()

if(KEYPOSE_BUILD_TESTS)
  keypose_require(doctest "doctest" doctest-dev)
  enable_testing()
  add_executable(keypose_tests
    tests/cpp/main.cpp
    tests/cpp/test_segment.cpp
    tests/cpp/test_gripper.cpp
    tests/cpp/test_events.cpp
    tests/cpp/test_keypose.cpp
    tests/cpp/test_align.cpp
    tests/cpp/test_authors.cpp
  )
  target_link_libraries(keypose_tests PRIVATE keypose_core doctest::doctest)
  # One ctest entry per doctest suite, so ctest names what failed.
  foreach(suite segment gripper events keypose)
    add_test(NAME ${suite} COMMAND keypose_tests --test-suite=${suite})
  endforeach()
  add_test(NAME align COMMAND keypose_tests --test-suite=align)
  add_test(NAME authors COMMAND keypose_tests --test-suite=authors)
endif()

if(KEYPOSE_BUILD_BENCHMARKS)
  add_executable(bench_label benchmarks/bench_label.cpp)
  target_link_libraries(bench_label PRIVATE keypose_core)
endif()

# --- reach ---
# Without it (KEYPOSE_WITH_REACH=OFF) the labeller, predictor and policies build and run
# without MuJoCo and FCL; keypose.reach then says how it was built.
option(KEYPOSE_WITH_REACH "Build the reachability maps (needs MuJoCo and FCL)" ON)
if(KEYPOSE_WITH_REACH)
  # Reachability maps (docs/reach.md): MuJoCo C API (2.2+, Debian libmujoco-dev; the PyPI mujoco
  # wheel's headers and library as a fallback) and FCL 0.7 (Debian libfcl-dev).
  # Debian's mujocoConfig.cmake names /usr/include/libqhull_r, which only libqhull-dev provides, so
  # look for the header and library directly.
  find_path(KEYPOSE_MUJOCO_INCLUDE mujoco/mujoco.h)
  find_library(KEYPOSE_MUJOCO_LIBRARY NAMES mujoco)
  if(KEYPOSE_MUJOCO_INCLUDE AND KEYPOSE_MUJOCO_LIBRARY)
    set(_keypose_mujoco_lib "${KEYPOSE_MUJOCO_LIBRARY}")
    set(_keypose_mujoco_inc "${KEYPOSE_MUJOCO_INCLUDE}")
  else()
    # Fallback: the mujoco wheel ships include/mujoco/*.h and libmujoco.so.<version>.
    find_package(Python 3.10 QUIET COMPONENTS Interpreter)
    if(Python_EXECUTABLE)
      execute_process(
        COMMAND ${Python_EXECUTABLE} -c "import mujoco, os; print(os.path.dirname(mujoco.__file__))"
        OUTPUT_VARIABLE _keypose_wheel OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
    endif()
    if(_keypose_wheel AND EXISTS "${_keypose_wheel}/include/mujoco/mujoco.h")
      file(GLOB _keypose_mujoco_lib "${_keypose_wheel}/libmujoco.so*")
      set(_keypose_mujoco_inc "${_keypose_wheel}/include")
    endif()
    if(NOT _keypose_mujoco_lib)
      message(FATAL_ERROR "MuJoCo (C API) not found: install the Debian package libmujoco-dev "
                          "(apt-get install libmujoco-dev), or the mujoco Python wheel.")
    endif()
    list(GET _keypose_mujoco_lib 0 _keypose_mujoco_lib)
    message(STATUS "keypose: MuJoCo from the Python wheel: ${_keypose_mujoco_lib}")
  endif()
  add_library(keypose_mujoco SHARED IMPORTED)
  set_target_properties(keypose_mujoco PROPERTIES
    IMPORTED_LOCATION "${_keypose_mujoco_lib}"
    INTERFACE_INCLUDE_DIRECTORIES "${_keypose_mujoco_inc}")
  keypose_require(fcl "FCL 0.7" libfcl-dev 0.7 CONFIG)
  add_library(keypose_reach STATIC
    cpp/src/reach/model.cpp
    cpp/src/reach/ik.cpp
    cpp/src/reach/grid.cpp
    cpp/src/reach/map.cpp
    cpp/src/reach/build.cpp
  )
  target_include_directories(keypose_reach PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/cpp/include)
  target_link_libraries(keypose_reach PUBLIC Eigen3::Eigen OpenMP::OpenMP_CXX ZLIB::ZLIB
                        PRIVATE keypose_mujoco fcl)
  target_compile_options(keypose_reach PRIVATE
    $<$<CXX_COMPILER_ID:GNU,Clang>:-Wall -Wextra -Wpedantic>)
  keypose_attach(keypose_reach BINDING bindings/reach.cpp SUITE reach TEST tests/cpp/test_reach.cpp
                 BENCHMARKS benchmarks/bench_reach.cpp)
  if(KEYPOSE_BUILD_TESTS)
    target_compile_definitions(keypose_tests PRIVATE
      KEYPOSE_REACH_TEST_DATA="${CMAKE_CURRENT_SOURCE_DIR}/tests/cpp/data")
  endif()
  if(KEYPOSE_BUILD_PYTHON)
    target_compile_definitions(_core PRIVATE KEYPOSE_WITH_REACH)
  endif()
endif()

# --- nn ---
# Inference engine for the trained networks (docs/predictor.md): plain C++17 and OpenMP. The
# kernels are compiled once per x86-64 level (v4 / v3 / baseline, each with its own vector width)
# and picked at run time, so a build runs on any x86-64 CPU at the speed of the one it has.
add_library(keypose_nn STATIC
  cpp/src/nn/tensor.cpp
  cpp/src/nn/json.cpp
  cpp/src/nn/weights.cpp
  cpp/src/nn/kernels.cpp
  cpp/src/nn/layers.cpp
  cpp/src/nn/predictor.cpp
  cpp/src/nn/scheduler.cpp
  cpp/src/nn/policy.cpp
)
# The sampler steps follow diffusers' float32 arithmetic operation by operation.
set_source_files_properties(cpp/src/nn/scheduler.cpp PROPERTIES COMPILE_OPTIONS
  "$<$<CXX_COMPILER_ID:GNU,Clang>:-ffp-contract=off>")
target_include_directories(keypose_nn PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/cpp/include)
keypose_require(nlohmann_json "nlohmann-json 3.9" nlohmann-json3-dev 3.9)
target_link_libraries(keypose_nn PUBLIC OpenMP::OpenMP_CXX ZLIB::ZLIB PRIVATE nlohmann_json::nlohmann_json)
# -Wno-psabi: the kernels' vector helpers are always inlined into functions of their own
# instruction set, so no vector crosses a call boundary with another calling convention.
target_compile_options(keypose_nn PRIVATE
  $<$<CXX_COMPILER_ID:GNU,Clang>:-Wall -Wextra -Wpedantic -ffp-contract=fast -Wno-psabi>)
keypose_attach(keypose_nn BINDING bindings/nn.cpp SUITE nn TEST tests/cpp/test_nn.cpp
               BENCHMARKS benchmarks/bench_predictor.cpp benchmarks/bench_policy.cpp)

# --- fuzzing ---
# libFuzzer harnesses of the C++ entry points that read untrusted bytes (tests/fuzz). With
# KEYPOSE_BUILD_FUZZERS (clang; the libraries should then be built with
# -fsanitize=fuzzer-no-link,address,undefined, as `make fuzz` does) each harness is a fuzzer;
# with the tests, each is also linked to a plain driver that replays its seed corpus.
option(KEYPOSE_BUILD_FUZZERS "Build libFuzzer harnesses (clang only)" OFF)
set(KEYPOSE_FUZZ_HARNESSES weights:keypose_nn label:keypose_core)
if(KEYPOSE_WITH_REACH)
  list(APPEND KEYPOSE_FUZZ_HARNESSES map:keypose_reach)
endif()
foreach(entry ${KEYPOSE_FUZZ_HARNESSES})
  string(REPLACE ":" ";" parts ${entry})
  list(GET parts 0 name)
  list(GET parts 1 library)
  if(KEYPOSE_BUILD_FUZZERS)
    add_executable(fuzz_${name} tests/fuzz/fuzz_${name}.cpp)
    target_compile_options(fuzz_${name} PRIVATE -fsanitize=fuzzer,address,undefined)
    target_link_options(fuzz_${name} PRIVATE -fsanitize=fuzzer,address,undefined)
    target_link_libraries(fuzz_${name} PRIVATE ${library})
  endif()
  if(KEYPOSE_BUILD_TESTS)
    add_executable(replay_${name} tests/fuzz/fuzz_${name}.cpp tests/fuzz/replay_main.cpp)
    target_link_libraries(replay_${name} PRIVATE ${library})
    add_test(NAME fuzz_corpus_${name}
             COMMAND replay_${name} ${CMAKE_CURRENT_SOURCE_DIR}/tests/fuzz/corpus/${name})
  endif()
endforeach()
