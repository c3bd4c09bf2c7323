# The wire contract. Generated C++ is a build output (never committed).
if(NOT TANDEM_BUILD_SERVICE)
  return()
endif()
find_package(Protobuf REQUIRED)

file(GLOB_RECURSE TANDEM_PROTO_FILES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tandem/*.proto)
set(TANDEM_PROTO_OUT ${CMAKE_CURRENT_BINARY_DIR}/gen)
file(MAKE_DIRECTORY ${TANDEM_PROTO_OUT})
set(TANDEM_PROTO_SRCS)
foreach(proto ${TANDEM_PROTO_FILES})
  file(RELATIVE_PATH rel ${CMAKE_CURRENT_SOURCE_DIR} ${proto})
  string(REGEX REPLACE "\\.proto$" "" base ${rel})
  set(cc ${TANDEM_PROTO_OUT}/${base}.pb.cc)
  set(h ${TANDEM_PROTO_OUT}/${base}.pb.h)
  add_custom_command(
    OUTPUT ${cc} ${h}
    COMMAND protobuf::protoc --cpp_out=${TANDEM_PROTO_OUT} -I ${CMAKE_CURRENT_SOURCE_DIR} ${proto}
    DEPENDS ${proto} protobuf::protoc
    COMMENT "protoc ${rel}")
  list(APPEND TANDEM_PROTO_SRCS ${cc})
endforeach()

add_library(tandem_proto STATIC ${TANDEM_PROTO_SRCS})
target_include_directories(tandem_proto PUBLIC ${TANDEM_PROTO_OUT})
target_link_libraries(tandem_proto PUBLIC protobuf::libprotobuf)
