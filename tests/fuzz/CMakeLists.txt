# The message-handler fuzz target. Always: tandem_fuzz_replay, a plain
# executable that runs the committed seed corpus (ctest fuzz_corpus_replay).
# With -DTANDEM_FUZZ=ON and clang: tandem_message_fuzzer, a libFuzzer binary
# (-fsanitize=fuzzer,address); see tests/fuzz/README.md and run_fuzzer.sh.
if(NOT TARGET tandem_server)
  return()
endif()
option(TANDEM_FUZZ "Build the libFuzzer target (needs clang and libclang_rt.fuzzer)" OFF)

add_library(tandem_fuzz_target STATIC message_fuzzer.cpp seeds.cpp)
target_link_libraries(tandem_fuzz_target PUBLIC tandem_server tandem_image_codec tandem_mesh_codec)
target_include_directories(tandem_fuzz_target PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
tandem_set_warnings(tandem_fuzz_target)

tandem_executable(tandem_fuzz_replay SOURCES corpus_replay.cpp DEPS tandem_fuzz_target)
add_test(NAME fuzz_corpus_replay COMMAND tandem_fuzz_replay ${CMAKE_CURRENT_SOURCE_DIR}/corpus/message)
set_tests_properties(fuzz_corpus_replay PROPERTIES TIMEOUT 300)

if(TANDEM_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "TANDEM_FUZZ needs clang (CXX=clang++-14); this is ${CMAKE_CXX_COMPILER_ID}")
  endif()
  add_executable(tandem_message_fuzzer libfuzzer_entry.cpp)
  target_compile_options(tandem_message_fuzzer PRIVATE -fsanitize=fuzzer,address)
  target_link_options(tandem_message_fuzzer PRIVATE -fsanitize=fuzzer,address)
  target_link_libraries(tandem_message_fuzzer PRIVATE tandem_fuzz_target)
endif()
