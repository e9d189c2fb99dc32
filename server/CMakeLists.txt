# scanclean-server: the gRPC server binary (the libraries live in the subdirectories, which
# the top-level CMakeLists.txt adds one by one).
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)

add_executable(scanclean-server main.cc)
target_compile_options(scanclean-server PRIVATE ${SCANCLEAN_WARNINGS})
target_link_libraries(scanclean-server PRIVATE
  scanclean_service scanclean_session gRPC::grpc++ gRPC::grpc++_reflection CLI11::CLI11
  spdlog::spdlog Threads::Threads)
