# server/mvs: CVA-MVSNet on LibTorch (needs only LibTorch and tandem_common;
# the training library and command also need tandem_render).
# Skipped, with a message, where LibTorch is absent.
find_package(Torch QUIET)
if(NOT Torch_FOUND)
  message(STATUS "server/mvs: LibTorch not found (set Torch_DIR); tandem_mvs is not built")
  return()
endif()

# CUDA-only code (streams, caching-allocator statistics) is compiled where
# the LibTorch has CUDA: Debian's 1.13 is CPU-only, PyTorch's wheels are not.
# Two small programs are compiled and linked against this LibTorch as a
# diagnostic; allocator statistics are left out only if the stream program
# builds and the statistics one does not (their API moved).
set(TANDEM_TORCH_CUDA OFF)
set(TANDEM_TORCH_MEMORY_STATS OFF)
set(TANDEM_TORCH_CUDA_GRAPHS OFF)
if(TARGET torch_cuda OR TARGET c10_cuda OR C10_CUDA_LIBRARY)
  include(CheckCXXSourceCompiles)
  set(CMAKE_REQUIRED_LIBRARIES ${TORCH_LIBRARIES})
  set(CMAKE_REQUIRED_INCLUDES ${TORCH_INCLUDE_DIRS})
  set(CMAKE_REQUIRED_FLAGS "${TORCH_CXX_FLAGS}")
  set(CMAKE_REQUIRED_QUIET ON)
  check_cxx_source_compiles([[
    #include <c10/cuda/CUDAGuard.h>
    #include <c10/cuda/CUDAStream.h>
    int main() {
      c10::cuda::CUDAStream s = c10::cuda::getStreamFromPool(false, 0);
      c10::cuda::CUDAStreamGuard g(c10::cuda::getStreamFromExternal(s.stream(), 0));
      return 0;
    }]] TANDEM_TORCH_HAS_CUDA_STREAMS)
  check_cxx_source_compiles([[
    #include <c10/cuda/CUDACachingAllocator.h>
    int main() {
      c10::cuda::CUDACachingAllocator::resetPeakStats(0);
      const auto stats = c10::cuda::CUDACachingAllocator::getDeviceStats(0);
      return int(stats.allocated_bytes[0].peak + stats.reserved_bytes[0].peak);
    }]] TANDEM_TORCH_HAS_MEMORY_STATS)
  check_cxx_source_compiles([[
    #include <ATen/cuda/CUDAGraph.h>
    int main() {
      at::cuda::CUDAGraph graph;
      graph.capture_begin();
      graph.capture_end();
      graph.replay();
      return 0;
    }]] TANDEM_TORCH_HAS_CUDA_GRAPHS)
  unset(CMAKE_REQUIRED_LIBRARIES)
  unset(CMAKE_REQUIRED_INCLUDES)
  unset(CMAKE_REQUIRED_FLAGS)
  unset(CMAKE_REQUIRED_QUIET)
  set(TANDEM_TORCH_CUDA ON)
  set(TANDEM_TORCH_MEMORY_STATS ON)
  set(TANDEM_TORCH_CUDA_GRAPHS ON)
  if(TANDEM_TORCH_HAS_CUDA_STREAMS AND NOT TANDEM_TORCH_HAS_MEMORY_STATS)
    set(TANDEM_TORCH_MEMORY_STATS OFF)
  endif()
  if(TANDEM_TORCH_HAS_CUDA_STREAMS AND NOT TANDEM_TORCH_HAS_CUDA_GRAPHS)
    set(TANDEM_TORCH_CUDA_GRAPHS OFF)
  endif()
  if(NOT TANDEM_TORCH_HAS_CUDA_STREAMS)
    message(WARNING "server/mvs: the CUDA stream test program did not build against this LibTorch "
                    "(see the configure log); building the CUDA code anyway")
  endif()
endif()
message(STATUS "server/mvs: LibTorch ${Torch_VERSION}, CUDA code ${TANDEM_TORCH_CUDA}, "
               "allocator statistics ${TANDEM_TORCH_MEMORY_STATS}, CUDA graphs ${TANDEM_TORCH_CUDA_GRAPHS}")

tandem_library(tandem_mvs
  SOURCES
    src/options.cpp
    src/network.cpp
    src/cva_mvsnet.cpp
    src/cuda_graph.cpp
    src/depth_range.cpp
    src/mvs_device.cpp
    src/tensor_file.cpp
    src/weight_file.cpp
    src/import_torchscript.cpp
    src/torchscript_mvsnet.cpp
  INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
  DEPS tandem_common
  PRIVATE_DEPS ${TORCH_LIBRARIES})
# Torch's headers stay private: the public headers do not include them.
target_include_directories(tandem_mvs SYSTEM PRIVATE ${TORCH_INCLUDE_DIRS})
target_compile_options(tandem_mvs PRIVATE ${TORCH_CXX_FLAGS})
# For tests that look inside (tests/mvs): where the Torch headers are.
set_target_properties(tandem_mvs PROPERTIES TANDEM_TORCH_INCLUDE_DIRS "${TORCH_INCLUDE_DIRS}"
                                            TANDEM_TORCH_CXX_FLAGS "${TORCH_CXX_FLAGS}")
# Public so that every target including the internal headers sees one layout.
if(TANDEM_TORCH_CUDA)
  target_compile_definitions(tandem_mvs PUBLIC TANDEM_TORCH_CUDA=1)
endif()
if(TANDEM_TORCH_MEMORY_STATS)
  target_compile_definitions(tandem_mvs PUBLIC TANDEM_TORCH_MEMORY_STATS=1)
endif()
if(TANDEM_TORCH_CUDA_GRAPHS)
  target_compile_definitions(tandem_mvs PUBLIC TANDEM_TORCH_CUDA_GRAPHS=1)
endif()

if(TARGET tandem_render AND TARGET tandem_eval)
  # Training on rendered windows (the renderer is not a dependency of the
  # inference library the server links).
  tandem_library(tandem_mvs_training
    SOURCES
      src/training_data.cpp
      src/trainer.cpp
    INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
    DEPS tandem_mvs tandem_render tandem_eval
    PRIVATE_DEPS ${TORCH_LIBRARIES})
  target_include_directories(tandem_mvs_training SYSTEM PRIVATE ${TORCH_INCLUDE_DIRS})
  target_compile_options(tandem_mvs_training PRIVATE ${TORCH_CXX_FLAGS})
  tandem_executable(tandem_mvs_train SOURCES apps/mvs_train.cpp DEPS tandem_mvs_training)
  tandem_executable(tandem_mvs_eval SOURCES apps/mvs_eval.cpp DEPS tandem_mvs_training)
  if(TANDEM_BUILD_BENCHMARKS)
    tandem_executable(tandem_bench_mvs SOURCES apps/bench_mvs.cpp DEPS tandem_mvs_training)
  endif()
endif()

tandem_executable(tandem_mvs_convert SOURCES apps/mvs_convert.cpp DEPS tandem_mvs)
if(TARGET tandem_dataset AND TARGET tandem_eval)
  tandem_executable(tandem_mvs_run SOURCES apps/mvs_run.cpp DEPS tandem_mvs tandem_dataset tandem_eval)
endif()
