#pragma once
// SIGTERM / SIGINT stop an agent or designer loop at its next period (no SA_RESTART needed:
// the loops wait with timeouts and check the flag).
#include <atomic>
#include <csignal>

namespace perron::cli {

inline std::atomic<bool>& stop_requested() {
  static std::atomic<bool> flag{false};
  return flag;
}

inline void install_stop_handlers() {
  struct sigaction sa {};
  sa.sa_handler = [](int) { stop_requested().store(true); };
  sigemptyset(&sa.sa_mask);
  sigaction(SIGTERM, &sa, nullptr);
  sigaction(SIGINT, &sa, nullptr);
}

}  // namespace perron::cli
