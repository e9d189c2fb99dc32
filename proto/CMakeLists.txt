# scanclean_proto: C++ messages and gRPC stubs generated from scanclean/v1/scanclean.proto.
# scanclean_wire: packing of point data into those messages, shared by server and clients.
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)

set(SCANCLEAN_PROTO_FILE scanclean/v1/scanclean.proto)
set(SCANCLEAN_PROTO_OUT ${CMAKE_CURRENT_BINARY_DIR}/generated)
set(SCANCLEAN_PROTO_SRCS
  ${SCANCLEAN_PROTO_OUT}/scanclean/v1/scanclean.pb.cc
  ${SCANCLEAN_PROTO_OUT}/scanclean/v1/scanclean.grpc.pb.cc)
set(SCANCLEAN_PROTO_HDRS
  ${SCANCLEAN_PROTO_OUT}/scanclean/v1/scanclean.pb.h
  ${SCANCLEAN_PROTO_OUT}/scanclean/v1/scanclean.grpc.pb.h)

add_custom_command(
  OUTPUT ${SCANCLEAN_PROTO_SRCS} ${SCANCLEAN_PROTO_HDRS}
  COMMAND ${CMAKE_COMMAND} -E make_directory ${SCANCLEAN_PROTO_OUT}
  COMMAND protobuf::protoc
    --proto_path=${CMAKE_CURRENT_SOURCE_DIR}
    --cpp_out=${SCANCLEAN_PROTO_OUT}
    --grpc_out=${SCANCLEAN_PROTO_OUT}
    --plugin=protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin>
    ${SCANCLEAN_PROTO_FILE}
  DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${SCANCLEAN_PROTO_FILE}
  WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR}
  COMMENT "Generating C++ code for ${SCANCLEAN_PROTO_FILE}"
  VERBATIM)

# Generated code: no project warnings.
add_library(scanclean_proto STATIC ${SCANCLEAN_PROTO_SRCS} ${SCANCLEAN_PROTO_HDRS})
target_include_directories(scanclean_proto PUBLIC ${SCANCLEAN_PROTO_OUT})
target_link_libraries(scanclean_proto PUBLIC gRPC::grpc++ protobuf::libprotobuf)

# Python messages and stubs for the integration test, generated into the build tree.
find_program(SCANCLEAN_GRPC_PYTHON_PLUGIN grpc_python_plugin)
if(SCANCLEAN_GRPC_PYTHON_PLUGIN)
  set(SCANCLEAN_PY_OUT ${CMAKE_CURRENT_BINARY_DIR}/python)
  set(SCANCLEAN_PY_FILES
    ${SCANCLEAN_PY_OUT}/scanclean/v1/scanclean_pb2.py
    ${SCANCLEAN_PY_OUT}/scanclean/v1/scanclean_pb2_grpc.py)
  add_custom_command(
    OUTPUT ${SCANCLEAN_PY_FILES}
    COMMAND ${CMAKE_COMMAND} -E make_directory ${SCANCLEAN_PY_OUT}
    COMMAND protobuf::protoc
      --proto_path=${CMAKE_CURRENT_SOURCE_DIR}
      --python_out=${SCANCLEAN_PY_OUT}
      --grpc_out=${SCANCLEAN_PY_OUT}
      --plugin=protoc-gen-grpc=${SCANCLEAN_GRPC_PYTHON_PLUGIN}
      ${SCANCLEAN_PROTO_FILE}
    DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${SCANCLEAN_PROTO_FILE}
    WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR}
    COMMENT "Generating Python code for ${SCANCLEAN_PROTO_FILE}"
    VERBATIM)
  add_custom_target(scanclean_proto_python ALL DEPENDS ${SCANCLEAN_PY_FILES})
  set(SCANCLEAN_PROTO_PYTHON_DIR ${SCANCLEAN_PY_OUT} CACHE INTERNAL "Generated Python stubs")
endif()

scanclean_library(scanclean_wire
  SOURCES
    wire/wire_codec.cc
  PUBLIC
    scanclean_proto scanclean_core absl::status absl::statusor absl::strings
)
