# client/: the camera-side part of TANDEM. vo/ is the direct sparse visual
# odometry (tracker, windowed photometric BA with marginalization, point
# management); apps/ its commands. Needs Ceres and OpenCV.
if(NOT TANDEM_BUILD_CLIENT)
  return()
endif()

find_package(Ceres REQUIRED)
find_package(OpenCV REQUIRED COMPONENTS core imgproc video calib3d)

file(GLOB TANDEM_VO_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/vo/src/*.cpp)
tandem_library(tandem_vo
  SOURCES ${TANDEM_VO_SOURCES}
  INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/vo/include
  DEPS tandem_common Eigen3::Eigen Threads::Threads
  PRIVATE_DEPS Ceres::ceres ${OpenCV_LIBS})
target_include_directories(tandem_vo SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})

tandem_add_parts(net apps)
