# common/: geometry, cameras, images, files, config, datasets, the synthetic
# renderer and evaluation. The core library needs Eigen and libpng only, so
# the GPU libraries can link it on a host without OpenCV or gRPC.

file(GLOB TANDEM_COMMON_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
list(REMOVE_ITEM TANDEM_COMMON_SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/src/config.cpp)
tandem_library(tandem_common
  SOURCES ${TANDEM_COMMON_SOURCES}
  INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
  DEPS Eigen3::Eigen Threads::Threads
  PRIVATE_DEPS PNG::PNG)

tandem_library(tandem_config
  SOURCES src/config.cpp
  DEPS tandem_common
  PRIVATE_DEPS yaml-cpp)

add_subdirectory(dataset)
add_subdirectory(render)
add_subdirectory(eval)
if(TANDEM_HAVE_CUDA)
  add_subdirectory(cuda)
endif()
