# Warnings and helpers shared by every target of the project.

function(tandem_set_warnings target)
  target_compile_options(${target} PRIVATE
    $<$<COMPILE_LANGUAGE:CXX>:-Wall -Wextra -Wno-unused-parameter>)
  if(TANDEM_WERROR)
    target_compile_options(${target} PRIVATE $<$<COMPILE_LANGUAGE:CXX>:-Werror>)
  endif()
endfunction()

# tandem_library(NAME SOURCES ... DEPS ...): a static library whose public
# headers live in <folder>/include.
function(tandem_library name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS;PRIVATE_DEPS;INCLUDES" ${ARGN})
  add_library(${name} STATIC ${ARG_SOURCES})
  target_include_directories(${name} PUBLIC ${ARG_INCLUDES})
  target_link_libraries(${name} PUBLIC ${ARG_DEPS} PRIVATE ${ARG_PRIVATE_DEPS})
  tandem_set_warnings(${name})
endfunction()

# tandem_executable(NAME SOURCES ... DEPS ...)
function(tandem_executable name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS})
  tandem_set_warnings(${name})
endfunction()

# tandem_test(NAME SOURCES ... DEPS ... [LABELS ...]): one GoogleTest binary,
# its tests registered with ctest one by one. Tests run from the build tree;
# TANDEM_SOURCE_DIR and TANDEM_SHARED_DATA_DIR (../shared/data beside the
# checkout) are compiled in so tests find their inputs.
function(tandem_test name)
  cmake_parse_arguments(ARG "" "TIMEOUT" "SOURCES;DEPS;LABELS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS} tandem_test_utils tandem_test_main GTest::gtest)
  tandem_set_warnings(${name})
  if(NOT ARG_TIMEOUT)
    set(ARG_TIMEOUT 600)
  endif()
  gtest_discover_tests(${name}
    DISCOVERY_TIMEOUT 60
    PROPERTIES TIMEOUT ${ARG_TIMEOUT} LABELS "${ARG_LABELS}")
endfunction()

# tandem_add_parts(dir ...): add_subdirectory for each part that is present.
# Parts land one at a time; a part whose folder is not in this checkout is
# reported (and its tests are then missing from ctest's count), not an error.
function(tandem_add_parts)
  foreach(dir ${ARGN})
    if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${dir}/CMakeLists.txt)
      add_subdirectory(${dir})
    else()
      file(RELATIVE_PATH where ${PROJECT_SOURCE_DIR} ${CMAKE_CURRENT_SOURCE_DIR}/${dir})
      message(STATUS "TANDEM: ${where} is not in this checkout; skipped")
    endif()
  endforeach()
endfunction()
