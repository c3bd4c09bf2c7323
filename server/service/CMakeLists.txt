# server/service: the gRPC mapping service (sessions, scheduler, streams).
# Image coding (libjpeg-turbo, libpng) has no gRPC dependency and is its own
# library, so an in-process client can share it.
find_package(JPEG REQUIRED)
tandem_library(tandem_image_codec
  SOURCES src/image_codec.cpp
  INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
  DEPS tandem_common
  PRIVATE_DEPS JPEG::JPEG PNG::PNG)

if(NOT TANDEM_BUILD_SERVICE OR NOT TARGET tandem_mesh_codec OR NOT TARGET tandem_proto)
  return()
endif()
find_package(gRPC CONFIG REQUIRED)
tandem_library(tandem_server
  SOURCES
    src/block_send_filter.cpp
    src/depth_filter.cpp
    src/depth_source.cpp
    src/map_backend.cpp
    src/mapping_server.cpp
    src/mesh_cache.cpp
    src/mesh_files.cpp
    src/placement.cpp
    src/scheduler.cpp
    src/session.cpp
    src/wire.cpp
    src/mvs_depth_source.cpp
  INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
  DEPS tandem_proto tandem_tsdf tandem_mesh_codec tandem_image_codec gRPC::grpc++
  PRIVATE_DEPS gRPC::grpc++_reflection)
# The committed default MVS weights are found under the source tree.
target_compile_definitions(tandem_server PRIVATE TANDEM_SERVICE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
# CVA-MVSNet depth (depth_source: cva_mvsnet) where server/mvs is built
# (LibTorch found); without it the server still builds and says so.
if(TARGET tandem_mvs)
  target_link_libraries(tandem_server PUBLIC tandem_mvs)
  target_compile_definitions(tandem_server PRIVATE TANDEM_SERVICE_HAVE_MVS=1)
endif()
# The CUDA TSDF map (map.device: auto|cuda) where server/tsdf built it.
if(TARGET tandem_tsdf_cuda)
  target_link_libraries(tandem_server PUBLIC tandem_tsdf_cuda)
  target_compile_definitions(tandem_server PRIVATE TANDEM_SERVICE_HAVE_CUDA_TSDF=1)
endif()
# Draco cost of the service's block meshes and what BlockSendFilter sends.
if(TANDEM_BUILD_BENCHMARKS AND TARGET tandem_render)
  tandem_executable(tandem_bench_mesh_codec SOURCES apps/bench_mesh_codec.cpp DEPS tandem_server tandem_render)
  # 16-bit depth PNG cost (the server's rendered depth) at each libpng setting.
  tandem_executable(tandem_bench_depth_png SOURCES apps/bench_depth_png.cpp
                    DEPS tandem_image_codec tandem_tsdf tandem_render PNG::PNG)
endif()
