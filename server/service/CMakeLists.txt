# scanclean_service: the gRPC service over the session layer. The only server code that
# includes generated *.pb.h files; no geometry here (tools and the session do the work).
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)

scanclean_library(scanclean_service
  SOURCES
    status_map.cc
    auth.cc
    tls.cc
    presence.cc
    cancel_timer.cc
    deadline.cc
    worker_pool.cc
    watcher_registry.cc
    service_core.cc
    convert.cc
    progress.cc
    request_window.cc
    tool_run.cc
    session_calls.cc
    session_page.cc
    tool_calls.cc
    latency_window.cc
    metrics.cc
    upload_reactor.cc
    download_reactor.cc
    edit_reactor.cc
    watch_reactor.cc
    classify_reactor.cc
    backup_reactor.cc
    scanclean_service.cc
  PUBLIC
    scanclean_session scanclean_tools scanclean_wire scanclean_proto gRPC::grpc++
    absl::status absl::statusor
  PRIVATE
    spdlog::spdlog absl::strings Threads::Threads
)
