# scanclean_client: a C++ client of the wire API (session handle, watch stream, replica).
# Links the shared wire codec, never the server's service code.
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)

scanclean_library(scanclean_client
  SOURCES
    connect.cc
    edit_stream.cc
    replica.cc
    session_handle.cc
  PUBLIC
    scanclean_wire scanclean_proto scanclean_core gRPC::grpc++ absl::status absl::statusor
  PRIVATE
    absl::strings Threads::Threads
)
