# scanclean-server: the gRPC server binary (the libraries live in the subdirectories, which
# the top-level CMakeLists.txt adds one by one).
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)

# The metrics endpoint's HTTP server (Debian's libcpp-httplib-dev, a compiled library whose
# pkg-config flags must match how it was built).
find_package(PkgConfig REQUIRED)
pkg_check_modules(CPP_HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)

add_executable(scanclean-server main.cc metrics_http.cc)
target_compile_options(scanclean-server PRIVATE ${SCANCLEAN_WARNINGS})
target_link_libraries(scanclean-server PRIVATE
  scanclean_service scanclean_session scanclean_core gRPC::grpc++ gRPC::grpc++_reflection
  CLI11::CLI11 spdlog::spdlog Threads::Threads PkgConfig::CPP_HTTPLIB)
