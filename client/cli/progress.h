// A progress bar on stderr, fed by an Interrupter's progress sink.
#ifndef SCANCLEAN_CLIENT_CLI_PROGRESS_H_
#define SCANCLEAN_CLIENT_CLI_PROGRESS_H_

#include <memory>
#include <mutex>
#include <string>

#include "server/core/interrupter.h"

namespace scanclean::cli {

// Owns the Interrupter handed to long operations. When enabled, draws
// "stage [#####.....]  42%" on one stderr line, redrawn at most once per percent, and clears
// it when done. Ctrl-C (SIGINT) cancels the running operation while one of these is alive.
class Progress {
 public:
  explicit Progress(bool enabled);
  ~Progress();
  Progress(const Progress&) = delete;
  Progress& operator=(const Progress&) = delete;

  const Interrupter* interrupter() const { return interrupter_.get(); }
  // Erases the bar (also done by the destructor).
  void Finish();

  // True when stderr is a terminal.
  static bool StderrIsTerminal();
  // Erases the bar of the live Progress, if one is drawn, before a line is printed; a later
  // update draws it again.
  static void EraseActive();

 private:
  void Draw(std::string_view stage, double fraction);

  bool enabled_;
  bool drawn_ = false;
  int last_percent_ = -1;
  std::string last_stage_;
  std::mutex mu_;
  std::unique_ptr<Interrupter> interrupter_;
};

}  // namespace scanclean::cli

#endif  // SCANCLEAN_CLIENT_CLI_PROGRESS_H_
