# client/: the camera-side part of TANDEM. vo/ is the direct sparse visual
# odometry (tracker, windowed photometric BA with marginalization, point
# management; needs Ceres and OpenCV, TANDEM_BUILD_CLIENT); net/ the network
# client (needs only the service parts, so a GPU host without OpenCV or Ceres
# builds it, the viewer and the server benchmark); apps/ the commands.
if(TANDEM_BUILD_CLIENT)
  find_package(Ceres REQUIRED)
  find_package(OpenCV REQUIRED COMPONENTS core imgproc video calib3d)

  file(GLOB TANDEM_VO_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/vo/src/*.cpp)
  tandem_library(tandem_vo
    SOURCES ${TANDEM_VO_SOURCES}
    INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/vo/include
    DEPS tandem_common Eigen3::Eigen Threads::Threads
    PRIVATE_DEPS Ceres::ceres ${OpenCV_LIBS})
  target_include_directories(tandem_vo SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
else()
  message(STATUS "TANDEM: client VO not built (TANDEM_BUILD_CLIENT=OFF); client/net and the viewer still are "
                 "where the service parts are")
endif()

tandem_add_parts(net apps)
