# The voxel-hashed TSDF: CPU reference implementation (+ CUDA when enabled).
# zlib deflates map files.
find_package(ZLIB REQUIRED)
tandem_library(tandem_tsdf
  SOURCES src/tsdf_map.cpp src/marching_cubes.cpp
  INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
  DEPS tandem_common
  PRIVATE_DEPS ZLIB::ZLIB)

tandem_executable(tandem_fuse SOURCES apps/fuse_sequence.cpp DEPS tandem_tsdf tandem_dataset tandem_config)

# Benchmark: our CPU map against Open3D's VoxelBlockGrid (CPU), and the CUDA
# map when it is built. Open3D is linked to this executable only. Generator
# expressions, so the order in which the optional targets are declared does
# not matter.
if(TANDEM_BUILD_BENCHMARKS)
  tandem_executable(tandem_bench_tsdf
    SOURCES apps/bench_tsdf.cpp
    DEPS tandem_tsdf $<TARGET_NAME_IF_EXISTS:tandem_render> $<TARGET_NAME_IF_EXISTS:tandem_tsdf_cuda>)
  target_compile_definitions(tandem_bench_tsdf PRIVATE
    $<$<TARGET_EXISTS:tandem_render>:TANDEM_BENCH_HAVE_RENDER>
    $<$<TARGET_EXISTS:tandem_tsdf_cuda>:TANDEM_BENCH_HAVE_CUDA>)
  find_package(Open3D QUIET)
  find_package(OpenMP QUIET COMPONENTS CXX)
  if(Open3D_FOUND AND OpenMP_CXX_FOUND)
    target_link_libraries(tandem_bench_tsdf PRIVATE Open3D::Open3D OpenMP::OpenMP_CXX)
    target_compile_definitions(tandem_bench_tsdf PRIVATE TANDEM_BENCH_HAVE_OPEN3D)
  else()
    message(STATUS "tandem_bench_tsdf: Open3D (with OpenMP) not found; its comparison is skipped")
  endif()
endif()

# The CUDA map (same behaviour as tandem_tsdf's TsdfMap, on a GPU). Kernels
# build with -fmad=false: the CPU reference does not contract a*b+c into FMAs,
# and bit-equal arithmetic makes both maps take the same discrete decisions
# (blocks, pixels, zero crossings); see src/cuda/README.md.
if(TANDEM_HAVE_CUDA)
  tandem_library(tandem_tsdf_cuda
    SOURCES src/cuda/tsdf_map_cuda.cpp src/cuda/block_hash.cu src/cuda/integrate.cu src/cuda/raycast.cu
            src/cuda/mesh.cu
    INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
    DEPS tandem_tsdf tandem_cuda_utils)
  target_compile_options(tandem_tsdf_cuda PRIVATE
    $<$<COMPILE_LANGUAGE:CUDA>:-fmad=false -Xcompiler=-Wall,-Wextra,-Wno-unused-parameter>)
endif()
