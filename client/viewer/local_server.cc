#include "client/viewer/local_server.h"

#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <thread>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/strip.h"

extern char** environ;

namespace scanclean::viewer {

std::string FindServerBinary(const std::string& flag) {
  if (!flag.empty()) return flag;
  std::error_code ec;
  const std::filesystem::path self = std::filesystem::read_symlink("/proc/self/exe", ec);
  if (!ec) {
    // Installed side by side, or the build tree (client/viewer next to server/).
    for (const std::filesystem::path& candidate :
         {self.parent_path() / "scanclean-server",
          self.parent_path().parent_path().parent_path() / "server" / "scanclean-server"}) {
      if (::access(candidate.c_str(), X_OK) == 0) return candidate.string();
    }
  }
  return "scanclean-server";
}

absl::StatusOr<std::unique_ptr<LocalServer>> LocalServer::Start(const std::string& server_binary) {
  std::string pattern =
      (std::filesystem::temp_directory_path() / "scanclean-viewer-XXXXXX").string();
  if (::mkdtemp(pattern.data()) == nullptr) {
    return absl::InternalError(
        absl::StrCat("cannot create a temporary directory: ", std::strerror(errno)));
  }
  std::unique_ptr<LocalServer> server(new LocalServer());
  server->dir_ = pattern;
  const std::string port_file = server->dir_ + "/port";
  const std::string data_dir = server->dir_ + "/data";
  const std::string log_file = server->dir_ + "/server.log";
  std::vector<std::string> args = {server_binary, "--listen",   "127.0.0.1:0", "--port-file",
                                   port_file,     "--data-dir", data_dir};
  std::vector<char*> argv;
  for (std::string& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  // The server's log goes to a file in the temporary directory, not over the viewer's output.
  posix_spawn_file_actions_addopen(&actions, STDOUT_FILENO, log_file.c_str(),
                                   O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_adddup2(&actions, STDOUT_FILENO, STDERR_FILENO);
  const int rc =
      posix_spawnp(&server->pid_, server_binary.c_str(), &actions, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  if (rc != 0) {
    server->pid_ = -1;
    return absl::NotFoundError(
        absl::StrCat("cannot start ", server_binary, ": ", std::strerror(rc)));
  }
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  while (std::chrono::steady_clock::now() < deadline) {
    int status = 0;
    if (::waitpid(server->pid_, &status, WNOHANG) == server->pid_) {
      server->pid_ = -1;
      return absl::UnavailableError(
          absl::StrCat(server_binary, " exited before listening (its log: ", log_file, ")"));
    }
    std::ifstream in(port_file);
    std::string line;
    int port = 0;
    if (in && std::getline(in, line) && absl::SimpleAtoi(absl::StripAsciiWhitespace(line), &port) &&
        port > 0) {
      server->target_ = absl::StrCat("127.0.0.1:", port);
      return server;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return absl::DeadlineExceededError(
      absl::StrCat(server_binary, " did not report a port within 30 s"));
}

LocalServer::~LocalServer() {
  if (pid_ > 0) {
    ::kill(pid_, SIGTERM);
    int status = 0;
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    while (::waitpid(pid_, &status, WNOHANG) == 0) {
      if (std::chrono::steady_clock::now() > deadline) {
        ::kill(pid_, SIGKILL);
        ::waitpid(pid_, &status, 0);
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
  }
  if (!dir_.empty()) {
    std::error_code ec;
    std::filesystem::remove_all(dir_, ec);
  }
}

}  // namespace scanclean::viewer
