# Tests of server/mvs (CVA-MVSNet). Suites are named mvs* and labelled "mvs".
# The reference-equality suite needs ../shared/data/reference_cva_mvsnet and
# skips (saying so) without it.
if(TARGET tandem_mvs)
  tandem_test(tandem_mvs_test
    SOURCES
      mvs_options_test.cpp
      cva_mvsnet_test.cpp
      reference_equality_test.cpp
    DEPS tandem_mvs tandem_render
    LABELS mvs
    TIMEOUT 900)
endif()
