# server/mvs: CVA-MVSNet on LibTorch (needs only LibTorch and tandem_common).
# Skipped, with a message, where LibTorch is absent.
find_package(Torch QUIET)
if(NOT Torch_FOUND)
  message(STATUS "server/mvs: LibTorch not found (set Torch_DIR); tandem_mvs is not built")
  return()
endif()

tandem_library(tandem_mvs
  SOURCES
    src/options.cpp
    src/network.cpp
    src/cva_mvsnet.cpp
    src/import_torchscript.cpp
    src/torchscript_mvsnet.cpp
  INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
  DEPS tandem_common
  PRIVATE_DEPS ${TORCH_LIBRARIES})
# Torch's headers stay private: the public headers do not include them.
target_include_directories(tandem_mvs SYSTEM PRIVATE ${TORCH_INCLUDE_DIRS})
target_compile_options(tandem_mvs PRIVATE ${TORCH_CXX_FLAGS})

if(TARGET tandem_dataset AND TARGET tandem_eval)
  tandem_executable(tandem_mvs_run SOURCES apps/mvs_run.cpp DEPS tandem_mvs tandem_dataset tandem_eval)
endif()
