# client/: the tracking client (visual odometry, network client, viewer).
if(NOT TANDEM_BUILD_CLIENT)
  return()
endif()
