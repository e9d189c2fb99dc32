#include "client/cli/progress.h"

#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <csignal>
#include <cstdio>

namespace scanclean::cli {
namespace {

std::atomic<Interrupter*> g_active{nullptr};
std::atomic<Progress*> g_bar{nullptr};

extern "C" void CancelOnSigint(int) {
  if (Interrupter* i = g_active.load()) i->Cancel();
}

}  // namespace

bool Progress::StderrIsTerminal() { return ::isatty(STDERR_FILENO) == 1; }

Progress::Progress(bool enabled) : enabled_(enabled) {
  if (enabled_) {
    interrupter_ = std::make_unique<Interrupter>(
        [this](std::string_view stage, double fraction) { Draw(stage, fraction); });
  } else {
    interrupter_ = std::make_unique<Interrupter>();
  }
  g_active.store(interrupter_.get());
  g_bar.store(this);
  std::signal(SIGINT, CancelOnSigint);
}

Progress::~Progress() {
  Finish();
  std::signal(SIGINT, SIG_DFL);
  g_active.store(nullptr);
  g_bar.store(nullptr);
}

void Progress::EraseActive() {
  if (Progress* bar = g_bar.load()) bar->Finish();
}

void Progress::Draw(std::string_view stage, double fraction) {
  const std::lock_guard<std::mutex> lock(mu_);
  const int percent = static_cast<int>(std::floor(std::clamp(fraction, 0.0, 1.0) * 100.0));
  if (percent == last_percent_ && stage == last_stage_) return;
  last_percent_ = percent;
  last_stage_ = std::string(stage);
  constexpr int kWidth = 30;
  char bar[kWidth + 1];
  const int filled = percent * kWidth / 100;
  for (int i = 0; i < kWidth; ++i) bar[i] = i < filled ? '#' : '.';
  bar[kWidth] = '\0';
  std::fprintf(stderr, "\r%-12.12s [%s] %3d%%", last_stage_.c_str(), bar, percent);
  std::fflush(stderr);
  drawn_ = true;
}

void Progress::Finish() {
  const std::lock_guard<std::mutex> lock(mu_);
  if (drawn_) {
    std::fprintf(stderr, "\r%*s\r", 12 + 3 + 30 + 5, "");
    std::fflush(stderr);
    drawn_ = false;
  }
}

}  // namespace scanclean::cli
