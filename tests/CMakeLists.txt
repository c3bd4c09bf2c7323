include(GoogleTest)

add_library(tandem_test_utils STATIC test_utils.cpp)
# main() of the test binaries (GoogleTest's plus the crash report).
add_library(tandem_test_main STATIC test_main.cpp)
target_link_libraries(tandem_test_main PUBLIC tandem_common GTest::gtest)
target_include_directories(tandem_test_utils PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(tandem_test_utils PUBLIC tandem_common GTest::gtest)
get_filename_component(TANDEM_SHARED_DATA_DIR "${PROJECT_SOURCE_DIR}/../shared/data" ABSOLUTE)
target_compile_definitions(tandem_test_utils PUBLIC
  TANDEM_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  TANDEM_SHARED_DATA_DIR="${TANDEM_SHARED_DATA_DIR}")
tandem_set_warnings(tandem_test_utils)

tandem_add_parts(common dataset render eval cuda tsdf client mvs service net dds fuzz system)
