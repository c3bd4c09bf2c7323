# Tests of server/mvs (CVA-MVSNet). Suites are named Mvs* and labelled "mvs".
# The reference-equality suite needs ../shared/data/reference_cva_mvsnet and
# skips (saying so) without it; the CUDA tests skip without a CUDA LibTorch
# and GPU.
if(TARGET tandem_mvs)
  set(mvs_test_sources
    mvs_options_test.cpp
    cva_mvsnet_test.cpp
    depth_range_test.cpp
    weight_file_test.cpp
    reference_equality_test.cpp)
  set(mvs_test_deps tandem_mvs tandem_render)
  if(TARGET tandem_mvs_training)
    list(APPEND mvs_test_sources trainer_test.cpp fast_inference_test.cpp half_range_test.cpp)
    list(APPEND mvs_test_deps tandem_mvs_training tandem_eval)
  endif()
  tandem_test(tandem_mvs_test
    SOURCES ${mvs_test_sources}
    DEPS ${mvs_test_deps}
    LABELS mvs
    TIMEOUT 900)
  # half_range_test.cpp looks inside the network (internal/network.h), which
  # includes LibTorch: the include folders and flags server/mvs found (the
  # libraries come with tandem_mvs).
  get_target_property(mvs_torch_includes tandem_mvs TANDEM_TORCH_INCLUDE_DIRS)
  get_target_property(mvs_torch_flags tandem_mvs TANDEM_TORCH_CXX_FLAGS)
  target_include_directories(tandem_mvs_test SYSTEM PRIVATE ${mvs_torch_includes})
  if(mvs_torch_flags)
    target_compile_options(tandem_mvs_test PRIVATE ${mvs_torch_flags})
  endif()
endif()
