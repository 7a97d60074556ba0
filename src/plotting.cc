#include "perron/plotting.hpp"

#include <fcntl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>
#include <vector>

namespace perron {

namespace {

// Runs argv, waits, returns the exit status (127 when it could not be started).
int run(const std::vector<std::string>& args, bool quiet = false) {
  std::vector<char*> argv;
  for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  const pid_t pid = fork();
  if (pid < 0) return 127;
  if (pid == 0) {
    if (quiet) {
      const int null_fd = open("/dev/null", O_WRONLY);
      if (null_fd >= 0) {
        dup2(null_fd, 1);
        dup2(null_fd, 2);
      }
    }
    execvp(argv[0], argv.data());
    _exit(127);
  }
  int status = 0;
  if (waitpid(pid, &status, 0) < 0) return 127;
  return WIFEXITED(status) ? WEXITSTATUS(status) : 128;
}

std::string python_interpreter() {
  if (const char* p = std::getenv("PERRON_PYTHON"); p && *p) return p;
  if (std::filesystem::exists("/usr/bin/python3")) return "/usr/bin/python3";
  return "python3";
}

}  // namespace

std::filesystem::path plot_script_path() {
  if (const char* p = std::getenv("PERRON_PLOT_SCRIPT"); p && *p) return p;
  const std::filesystem::path source =
      std::filesystem::path(PERRON_PYTHON_SOURCE_DIR) / "perron_plot.py";
  if (std::filesystem::exists(source)) return source;
  return std::filesystem::path(PERRON_PYTHON_INSTALL_DIR) / "perron_plot.py";
}

PlotOutcome plot_results(const std::filesystem::path& out_dir) {
  const auto script = plot_script_path();
  if (!std::filesystem::exists(script)) {
    return {false, "plotting script not found at " + script.string() + " (use --no-plots)"};
  }
  const std::string python = python_interpreter();
  // Check matplotlib first so that a missing package gives a clear message, not a traceback.
  if (run({python, "-c", "import matplotlib"}, true) != 0) {
    return {false,
            python +
                " cannot import matplotlib: install python3-matplotlib "
                "(apt-get install python3-matplotlib), set PERRON_PYTHON, or use --no-plots"};
  }
  const int status = run(
      {python, script.string(), "--timeseries", (out_dir / "timeseries.csv").string(), "--summary",
       (out_dir / "summary.json").string(), "--out-dir", (out_dir / "figures").string()});
  if (status != 0) return {false, "plotting failed (exit " + std::to_string(status) + ")"};
  return {true, {}};
}

}  // namespace perron
