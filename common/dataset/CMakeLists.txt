# Dataset readers (no OpenCV) and the live camera (OpenCV VideoCapture).
tandem_library(tandem_dataset
  SOURCES src/dataset.cpp
  INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
  DEPS tandem_common
  PRIVATE_DEPS yaml-cpp)

find_package(OpenCV QUIET COMPONENTS core imgproc videoio)
if(OpenCV_FOUND)
  tandem_library(tandem_dataset_live
    SOURCES src/live_camera.cpp
    DEPS tandem_dataset
    PRIVATE_DEPS opencv_core opencv_imgproc opencv_videoio)
  target_include_directories(tandem_dataset_live SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
else()
  message(STATUS "OpenCV not found: the live camera source (tandem_dataset_live) is not built")
endif()
