# The wire contract. Generated C++ (messages and gRPC stubs) is a build
# output, never committed.
if(NOT TANDEM_BUILD_SERVICE)
  return()
endif()
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)

file(GLOB_RECURSE TANDEM_PROTO_FILES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tandem/*.proto)
set(TANDEM_PROTO_OUT ${CMAKE_CURRENT_BINARY_DIR}/gen)
file(MAKE_DIRECTORY ${TANDEM_PROTO_OUT})
set(TANDEM_PROTO_SRCS)
foreach(proto ${TANDEM_PROTO_FILES})
  file(RELATIVE_PATH rel ${CMAKE_CURRENT_SOURCE_DIR} ${proto})
  string(REGEX REPLACE "\\.proto$" "" base ${rel})
  set(outputs ${TANDEM_PROTO_OUT}/${base}.pb.cc ${TANDEM_PROTO_OUT}/${base}.pb.h)
  set(grpc_args)
  file(READ ${proto} proto_text)
  if(proto_text MATCHES "\nservice ")
    list(APPEND outputs ${TANDEM_PROTO_OUT}/${base}.grpc.pb.cc ${TANDEM_PROTO_OUT}/${base}.grpc.pb.h)
    set(grpc_args --grpc_out=${TANDEM_PROTO_OUT} --plugin=protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin>)
  endif()
  add_custom_command(
    OUTPUT ${outputs}
    COMMAND protobuf::protoc --cpp_out=${TANDEM_PROTO_OUT} ${grpc_args} -I ${CMAKE_CURRENT_SOURCE_DIR} ${proto}
    DEPENDS ${proto} protobuf::protoc
    COMMENT "protoc ${rel}")
  list(FILTER outputs INCLUDE REGEX "\\.cc$")
  list(APPEND TANDEM_PROTO_SRCS ${outputs})
endforeach()

add_library(tandem_proto STATIC ${TANDEM_PROTO_SRCS})
target_include_directories(tandem_proto PUBLIC ${TANDEM_PROTO_OUT})
target_link_libraries(tandem_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
