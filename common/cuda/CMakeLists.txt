# CUDA helpers: built only with CUDA (CI compiles them; tests run on a GPU).
tandem_library(tandem_cuda_utils
  SOURCES src/cuda_utils.cpp src/fill.cu
  INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
  DEPS tandem_common CUDA::cudart)
