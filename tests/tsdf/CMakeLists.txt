tandem_test(tsdf_map_test SOURCES tsdf_map_test.cpp DEPS tandem_tsdf)
if(TARGET tandem_render AND TARGET tandem_eval)
  tandem_test(tsdf_synthetic_test SOURCES tsdf_synthetic_test.cpp DEPS tandem_tsdf tandem_render tandem_eval)
endif()
