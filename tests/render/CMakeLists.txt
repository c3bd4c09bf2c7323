# Tests of common/render (the synthetic renderer). One binary, one file per
# unit; every suite is named render* (e.g. renderScene) and labelled "render", so both
# `ctest -R render` and `ctest -L render` select them.
tandem_test(tandem_render_test
  SOURCES
    random_test.cpp
    material_test.cpp
    scene_test.cpp
    renderer_test.cpp
    trajectory_test.cpp
    photometric_test.cpp
    sequence_test.cpp
  DEPS tandem_render tandem_config
  LABELS render)
