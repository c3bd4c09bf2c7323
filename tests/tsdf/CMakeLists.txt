tandem_test(tsdf_map_test SOURCES tsdf_map_test.cpp DEPS tandem_tsdf)
