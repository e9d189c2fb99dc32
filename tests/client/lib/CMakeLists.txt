# The client library (client/lib): the replica a viewer keeps from a Watch stream.
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)

scanclean_test(replica_test
  SOURCES replica_test.cc
  LIBS scanclean_client scanclean_core)
