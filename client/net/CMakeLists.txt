# client/net: the tracking client's network side (tandem_client_net): the
# Track stream with reconnect/resume, the VO wiring, and mesh following for
# viewers. Needs the service parts (proto, gRPC, image and mesh codecs).
if(NOT TANDEM_BUILD_SERVICE OR NOT TARGET tandem_proto OR NOT TARGET tandem_image_codec OR NOT TARGET tandem_mesh_codec)
  message(STATUS "TANDEM: client/net skipped (needs the service parts)")
  return()
endif()
find_package(gRPC CONFIG REQUIRED)
tandem_library(tandem_client_net
  SOURCES src/channel.cpp src/mapping_client.cpp src/mesh_follower.cpp src/vo_link.cpp
  INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
  DEPS tandem_common tandem_vo Threads::Threads
  PRIVATE_DEPS tandem_proto tandem_image_codec tandem_mesh_codec gRPC::grpc++)
