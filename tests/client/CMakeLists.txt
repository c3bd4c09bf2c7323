# Tests of client/vo. Suites are named vo* and labelled "client".
if(NOT TARGET tandem_vo)  # TANDEM_BUILD_CLIENT=OFF (a GPU host without OpenCV / Ceres)
  return()
endif()
tandem_test(tandem_vo_test
  SOURCES
    vo_test_scene.cpp
    coarse_tracker_test.cpp
    points_test.cpp
    visual_odometry_test.cpp
    window_test.cpp
    vo_events_test.cpp
  DEPS tandem_vo tandem_render tandem_dataset tandem_eval
  LABELS client
  TIMEOUT 300)
tandem_test(tandem_photometric_test
  SOURCES photometric_test.cpp
  DEPS tandem_vo
  LABELS client)
if(TARGET tandem_vo_run AND TARGET tandem_render_sequence AND TARGET tandem_eval_cli)
  # The command's TUM outputs, read back by tandem_eval.
  add_test(NAME vo_run_cli_tum_outputs
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/vo_run_cli_test.sh $<TARGET_FILE:tandem_render_sequence>
                   $<TARGET_FILE:tandem_vo_run> $<TARGET_FILE:tandem_eval_cli>)
  set_tests_properties(vo_run_cli_tum_outputs PROPERTIES TIMEOUT 300 LABELS client)
endif()
# tandem_run's pipeline (client/apps: RunPipelineSession, the per-map
# evaluation) with the real VO on rendered frames and the real server
# in process: a tracking reset gives two sessions, evaluated one by one.
if(TARGET tandem_pipeline_session AND TARGET tandem_render)
  tandem_test(pipeline_session_test SOURCES pipeline_session_test.cpp vo_test_scene.cpp
              DEPS tandem_pipeline_session tandem_render LABELS client TIMEOUT 300)
endif()
