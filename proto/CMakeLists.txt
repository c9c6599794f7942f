# The public API, hasel.shoulder.v1: C++ messages and gRPC stubs for the service and the CLI, and
# Python stubs (grpc_python_plugin) into build/python for the lab-script package. Nothing generated
# is committed.
set(HASEL_PROTOS ${CMAKE_CURRENT_SOURCE_DIR}/hasel/shoulder/v1/shoulder.proto)

add_library(hasel_proto)
target_sources(hasel_proto PRIVATE ${HASEL_PROTOS})
protobuf_generate(TARGET hasel_proto LANGUAGE cpp IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR}
  PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR})
protobuf_generate(TARGET hasel_proto LANGUAGE grpc IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR}
  PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR}
  GENERATE_EXTENSIONS .grpc.pb.h .grpc.pb.cc
  PLUGIN "protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin>")
# SYSTEM: generated code is not held to our warning policy (-Woverloaded-virtual fires inside it).
target_include_directories(hasel_proto SYSTEM PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_BINARY_DIR}>)
target_link_libraries(hasel_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
add_library(hasel::proto ALIAS hasel_proto)

# Python: messages and the gRPC stubs, as a target of their own.
set(HASEL_PY_OUT ${CMAKE_BINARY_DIR}/python)
file(MAKE_DIRECTORY ${HASEL_PY_OUT})
protobuf_generate(LANGUAGE python OUT_VAR HASEL_PY_MSG PROTOS ${HASEL_PROTOS}
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR} PROTOC_OUT_DIR ${HASEL_PY_OUT})
protobuf_generate(LANGUAGE grpc_python OUT_VAR HASEL_PY_GRPC PROTOS ${HASEL_PROTOS}
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR} PROTOC_OUT_DIR ${HASEL_PY_OUT}
  GENERATE_EXTENSIONS _pb2_grpc.py
  PLUGIN "protoc-gen-grpc_python=$<TARGET_FILE:gRPC::grpc_python_plugin>")
add_custom_target(hasel_proto_python ALL DEPENDS ${HASEL_PY_MSG} ${HASEL_PY_GRPC})
