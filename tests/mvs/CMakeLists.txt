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
    list(APPEND mvs_test_sources trainer_test.cpp fast_inference_test.cpp)
    list(APPEND mvs_test_deps tandem_mvs_training tandem_eval)
  endif()
  tandem_test(tandem_mvs_test
    SOURCES ${mvs_test_sources}
    DEPS ${mvs_test_deps}
    LABELS mvs
    TIMEOUT 900)
endif()
