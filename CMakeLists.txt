cmake_minimum_required(VERSION 3.22)
project(tandem_service VERSION 0.1.0 LANGUAGES C CXX)

# ---- Options -----------------------------------------------------------------
# CUDA: AUTO builds the CUDA targets when nvcc is found (CI compiles them with no
# GPU to run them); ON requires it; OFF never uses it.
set(TANDEM_CUDA AUTO CACHE STRING "Build CUDA targets: AUTO, ON or OFF")
set_property(CACHE TANDEM_CUDA PROPERTY STRINGS AUTO ON OFF)
# The parts that need client/service dependencies (OpenCV, Ceres, gRPC, DDS).
# A GPU build host with only CUDA, Eigen and LibTorch sets these OFF.
option(TANDEM_BUILD_CLIENT "Build the client (needs OpenCV, Ceres)" ON)
option(TANDEM_BUILD_SERVICE "Build the gRPC/DDS service parts" ON)
option(TANDEM_BUILD_TESTS "Build the GoogleTest suite" ON)
option(TANDEM_BUILD_BENCHMARKS "Build the benchmark executables" ON)
option(TANDEM_WERROR "Treat warnings as errors" ON)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  set(CMAKE_CXX_COMPILER_LAUNCHER ${CCACHE_PROGRAM})
  set(CMAKE_C_COMPILER_LAUNCHER ${CCACHE_PROGRAM})
  set(CMAKE_CUDA_COMPILER_LAUNCHER ${CCACHE_PROGRAM})
endif()

list(APPEND CMAKE_MODULE_PATH ${CMAKE_CURRENT_SOURCE_DIR}/cmake)
include(TandemHelpers)
include(TandemCuda)

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(Threads REQUIRED)
find_package(PNG REQUIRED)
find_package(yaml-cpp REQUIRED)

if(TANDEM_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
endif()

add_subdirectory(common)
add_subdirectory(proto)
add_subdirectory(server)
add_subdirectory(client)
if(TANDEM_BUILD_TESTS)
  add_subdirectory(tests)
endif()

message(STATUS "TANDEM: CUDA=${TANDEM_HAVE_CUDA} client=${TANDEM_BUILD_CLIENT} "
               "service=${TANDEM_BUILD_SERVICE} tests=${TANDEM_BUILD_TESTS}")
