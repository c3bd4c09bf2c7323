# Tests of server/mesh and server/service.
if(TARGET tandem_mesh_codec AND TARGET tandem_render)
  tandem_test(mesh_codec_test SOURCES mesh_codec_test.cpp DEPS tandem_mesh_codec tandem_tsdf tandem_render)
endif()
