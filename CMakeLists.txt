cmake_minimum_required(VERSION 3.25)
# The release's version; the programs show `git describe`'s (cmake/HaselVersion.cmake), and this
# one only where there is no git. Bumped with each release tag (docs/DEPLOY.md).
project(hasel_shoulder VERSION 0.15.0 LANGUAGES CXX)
include(cmake/HaselVersion.cmake)

# Release by default: the realtime-factor and tick figures in docs/PERFORMANCE.md are Release figures.
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

option(HASEL_STRICT "Treat warnings as errors (CI turns this on)" OFF)
option(HASEL_BUILD_TESTS "Build the tests" ON)
option(HASEL_BUILD_BENCH "Build the Google Benchmark targets" ON)
set(HASEL_SANITIZE "" CACHE STRING "Sanitizers: '', 'address,undefined' or 'thread'")

# Warnings go on every project target through this interface library, never directory-wide.
add_library(hasel_warnings INTERFACE)
target_compile_options(hasel_warnings INTERFACE -Wall -Wextra -Wpedantic -Wshadow -Wconversion
  -Wno-sign-conversion -Wnon-virtual-dtor -Wold-style-cast -Woverloaded-virtual)
if(HASEL_STRICT)
  target_compile_options(hasel_warnings INTERFACE -Werror)
endif()
if(HASEL_SANITIZE)
  target_compile_options(hasel_warnings INTERFACE -fsanitize=${HASEL_SANITIZE} -fno-omit-frame-pointer)
  target_link_options(hasel_warnings INTERFACE -fsanitize=${HASEL_SANITIZE})
endif()
# libFuzzer targets (clang only): every project target is instrumented for coverage; the fuzz
# executables link libFuzzer's main (tests/CMakeLists.txt).
option(HASEL_FUZZ "Build the libFuzzer targets (needs clang++)" OFF)
if(HASEL_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "HASEL_FUZZ needs clang++ (configure with -DCMAKE_CXX_COMPILER=clang++)")
  endif()
  target_compile_options(hasel_warnings INTERFACE -fsanitize=fuzzer-no-link)
endif()
add_library(hasel::warnings ALIAS hasel_warnings)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(yaml-cpp REQUIRED)
find_package(spdlog REQUIRED)
find_package(CLI11 CONFIG QUIET)
find_package(Threads REQUIRED)
find_package(Boost 1.74 REQUIRED)
find_package(tinyxml2 CONFIG REQUIRED)
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)

add_subdirectory(version)
add_subdirectory(proto)
add_subdirectory(common)
add_subdirectory(drivers)
add_subdirectory(estimation)
add_subdirectory(control)
add_subdirectory(safety)
add_subdirectory(rig)
add_subdirectory(experiments)
add_subdirectory(service)
add_subdirectory(clients)
include(cmake/HaselInstall.cmake)

if(HASEL_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  add_subdirectory(tests)
  # `cmake --install` into a temporary prefix: the layout, the unit (systemd-analyze verify where
  # it exists), --version. A few seconds (docs/DEPLOY.md); needs the programs built.
  # Its JUnit report goes where scripts/test.sh's summary reads the others (tests/CMakeLists.txt).
  add_test(NAME install.layout COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider
    -o junit_family=xunit1 --rootdir=${PROJECT_SOURCE_DIR}
    --junitxml=${PROJECT_BINARY_DIR}/tests/install.layout.junit.xml ${PROJECT_SOURCE_DIR}/tests/install/test_install.py)
  set_tests_properties(install.layout PROPERTIES LABELS install TIMEOUT 120
    ENVIRONMENT "HASEL_BUILD_DIR=${PROJECT_BINARY_DIR};HASEL_VERSION=${HASEL_VERSION}")
endif()
if(HASEL_BUILD_BENCH)
  find_package(benchmark REQUIRED)
  add_subdirectory(bench)
endif()
