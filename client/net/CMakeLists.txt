# client/net: the tracking client's network side. tandem_client_net (the
# Track stream with reconnect/resume, channel security, mesh following for
# viewers) needs only the service parts (proto, gRPC, image and mesh codecs);
# tandem_vo_link (the VO wiring) adds the VO and exists where it is built.
if(NOT TANDEM_BUILD_SERVICE OR NOT TARGET tandem_proto OR NOT TARGET tandem_image_codec OR NOT TARGET tandem_mesh_codec)
  message(STATUS "TANDEM: client/net skipped (needs the service parts)")
  return()
endif()
find_package(gRPC CONFIG REQUIRED)
tandem_library(tandem_client_net
  SOURCES src/channel.cpp src/mapping_client.cpp src/mesh_follower.cpp
  INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
  DEPS tandem_common Threads::Threads
  PRIVATE_DEPS tandem_proto tandem_image_codec tandem_mesh_codec gRPC::grpc++)
if(TARGET tandem_vo)
  tandem_library(tandem_vo_link
    SOURCES src/vo_link.cpp
    DEPS tandem_client_net tandem_vo)
endif()
