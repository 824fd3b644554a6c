cmake_minimum_required(VERSION 3.25)
project(nailforce VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()

include(cmake/Warnings.cmake)
# Directories to leave out of this build tree (e.g. "drivers/force;tests/drivers/force"),
# for working on one part while another is mid-change. Empty in CI.
set(NF_SKIP_DIRS "" CACHE STRING "Source directories to leave out of the build")
# libFuzzer binaries for tests/fuzz (clang only; scripts/fuzz sets it). The corpus replay
# tests are built either way.
option(NF_FUZZ "Build libFuzzer targets (clang)" OFF)
enable_testing()

# Dependencies: all Debian packages, listed in scripts/deps.txt.
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs features2d calib3d video)
find_package(HDF5 REQUIRED COMPONENTS C)
find_package(nlohmann_json 3 REQUIRED)
find_package(tomlplusplus 3 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(GTest REQUIRED)
find_package(benchmark REQUIRED)
find_package(Threads REQUIRED)
find_package(PkgConfig REQUIRED)

# Version string compiled into files we write (provenance).
configure_file(cmake/version.h.in ${CMAKE_BINARY_DIR}/generated/nailforce/version.h @ONLY)

# Every target includes from the repository root: #include "estimator/linear_model.h".
set(NF_INCLUDE_ROOT ${CMAKE_SOURCE_DIR} ${CMAKE_BINARY_DIR}/generated)

# Lowest layer first (docs/architecture.md; scripts/check-layers holds the includes to it).
add_subdirectory(common)
add_subdirectory(session)
add_subdirectory(estimator)
add_subdirectory(drivers)
add_subdirectory(control)
add_subdirectory(tools/phantom)
add_subdirectory(daemon)
add_subdirectory(tests)
add_subdirectory(bench)
add_subdirectory(systemd)
add_subdirectory(man)
include(cmake/Packaging.cmake)
