if(TARGET tandem_cuda_utils)
  tandem_test(cuda_utils_test SOURCES cuda_utils_test.cpp DEPS tandem_cuda_utils LABELS gpu)
endif()
