#include "perron/plotting.hpp"

#include <fcntl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <stdexcept>
#include <string_view>
#include <system_error>

#include "perron/error.hpp"

#ifndef PERRON_PYTHON_RELATIVE_DIR
#define PERRON_PYTHON_RELATIVE_DIR "../share/perron/python"
#endif

namespace perron {

namespace {

namespace fs = std::filesystem;

struct ChildResult {
  int exec_errno = 0;  // != 0: the interpreter could not be started
  bool exited = false;
  int status = 0;  // exit status, or the signal when !exited
  std::string stderr_text;
};

// At most this much of the child's stderr is kept (the end of it: that is where the error is).
constexpr std::size_t kKeptOutput = 64 * 1024;

// Runs argv with stdin and stdout on /dev/null and stderr captured; waits for it.
ChildResult run_captured(const std::vector<std::string>& args) {
  std::vector<char*> argv;
  for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  ChildResult result;
  int out[2], exec_status[2];
  if (::pipe2(out, O_CLOEXEC) != 0) {
    result.exec_errno = errno;
    return result;
  }
  // exec failure is reported through a second close-on-exec pipe: EOF on it means exec worked.
  if (::pipe2(exec_status, O_CLOEXEC) != 0) {
    result.exec_errno = errno;
    ::close(out[0]);
    ::close(out[1]);
    return result;
  }
  const pid_t pid = ::fork();
  if (pid < 0) {
    result.exec_errno = errno;
    for (const int fd : {out[0], out[1], exec_status[0], exec_status[1]}) ::close(fd);
    return result;
  }
  if (pid == 0) {
    // Only async-signal-safe calls between fork and exec (the parent may have threads).
    const int null_fd = ::open("/dev/null", O_RDWR);
    if (null_fd >= 0) {
      ::dup2(null_fd, 0);
      ::dup2(null_fd, 1);
    }
    ::dup2(out[1], 2);
    ::execv(argv[0], argv.data());
    const int err = errno;
    [[maybe_unused]] const ssize_t n = ::write(exec_status[1], &err, sizeof err);
    ::_exit(127);
  }
  ::close(out[1]);
  ::close(exec_status[1]);
  char buffer[4096];
  for (;;) {
    const ssize_t n = ::read(out[0], buffer, sizeof buffer);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;
    result.stderr_text.append(buffer, static_cast<std::size_t>(n));
    if (result.stderr_text.size() > 2 * kKeptOutput)
      result.stderr_text.erase(0, result.stderr_text.size() - kKeptOutput);
  }
  ::close(out[0]);
  int err = 0;
  ssize_t got;
  do {
    got = ::read(exec_status[0], &err, sizeof err);
  } while (got < 0 && errno == EINTR);
  ::close(exec_status[0]);
  if (got == static_cast<ssize_t>(sizeof err)) result.exec_errno = err;
  int status = 0;
  while (::waitpid(pid, &status, 0) < 0) {
    if (errno != EINTR) {
      result.exec_errno = errno;
      return result;
    }
  }
  result.exited = WIFEXITED(status);
  result.status = result.exited ? WEXITSTATUS(status) : WTERMSIG(status);
  return result;
}

std::vector<std::string_view> lines_of(std::string_view text) {
  std::vector<std::string_view> lines;
  while (!text.empty()) {
    const std::size_t nl = text.find('\n');
    std::string_view line = text.substr(0, nl);
    while (!line.empty() && (line.back() == '\r' || line.back() == ' ' || line.back() == '\t'))
      line.remove_suffix(1);
    lines.push_back(line);
    if (nl == std::string_view::npos) break;
    text.remove_prefix(nl + 1);
  }
  return lines;
}

bool starts_with(std::string_view s, std::string_view prefix) {
  return s.substr(0, prefix.size()) == prefix;
}

void strip_prefix(std::string_view& s, std::string_view prefix) {
  if (starts_with(s, prefix)) s.remove_prefix(prefix.size());
}

// One line for a message: control bytes escaped, bounded length.
std::string one_line(std::string_view s) {
  constexpr std::size_t kMax = 300;
  std::string out = printable(s.substr(0, kMax));
  if (s.size() > kMax) out += "...";
  return out;
}

// The line that says what went wrong: the last non-blank one (for a Python traceback, the
// "ExceptionType: message" line after the frames), without the plotter's own prefix.
std::string last_meaningful_line(std::string_view text) {
  const auto lines = lines_of(text);
  for (auto it = lines.rbegin(); it != lines.rend(); ++it) {
    std::string_view line = *it;
    while (!line.empty() && (line.front() == ' ' || line.front() == '\t')) line.remove_prefix(1);
    if (line.empty()) continue;
    strip_prefix(line, "perron: error: ");
    return one_line(line);
  }
  return {};
}

// Warnings: one per line that is not indented (Python prints the offending source line of a
// warning indented below it), deduplicated, in order.
std::vector<std::string> warning_lines(std::string_view text) {
  std::vector<std::string> out;
  for (std::string_view line : lines_of(text)) {
    if (line.empty() || line.front() == ' ' || line.front() == '\t') continue;
    strip_prefix(line, "perron: warning: ");
    std::string w = one_line(line);
    bool seen = false;
    for (const std::string& o : out) seen = seen || o == w;
    if (!seen) out.push_back(std::move(w));
  }
  return out;
}

}  // namespace

void PlotOptions::validate() const {
  if (python.empty()) throw std::invalid_argument("PlotOptions::python must not be empty");
  if (script.empty()) throw std::invalid_argument("PlotOptions::script must not be empty");
}

PlotOutcome plot_results(const fs::path& out_dir, const PlotOptions& options) {
  options.validate();
  std::error_code ec;
  if (!fs::is_regular_file(options.script, ec)) {
    return {
        false,
        "plotting module not found at " + one_line(options.script.string()) + " (use --no-plots)",
        {}};
  }
  std::vector<std::string> args = {options.python.string()};
  // -W ignore silences the warnings module (matplotlib's UserWarnings) for the whole run;
  // --quiet makes the module also drop its logging warnings.
  if (options.quiet) args.insert(args.end(), {"-W", "ignore"});
  args.insert(
      args.end(),
      {options.script.string(), "--timeseries", (out_dir / "timeseries.csv").string(), "--summary",
       (out_dir / "summary.json").string(), "--out-dir", (out_dir / "figures").string()});
  if (options.quiet) args.emplace_back("--quiet");

  const ChildResult child = run_captured(args);
  PlotOutcome outcome;
  if (child.exec_errno != 0) {
    outcome.message = "cannot run " + one_line(options.python.string()) + ": " +
                      std::generic_category().message(child.exec_errno) + " (use --no-plots)";
    return outcome;
  }
  if (child.exited && child.status == 0) {
    outcome.ok = true;
    if (!options.quiet) outcome.warnings = warning_lines(child.stderr_text);
    return outcome;
  }
  const std::string why = last_meaningful_line(child.stderr_text);
  outcome.message = child.exited ? "plotting failed (exit " + std::to_string(child.status) + ")"
                                 : "plotting was killed by signal " + std::to_string(child.status);
  if (!why.empty()) outcome.message += ": " + why;
  if (why.find("cannot import matplotlib") != std::string::npos)
    outcome.message += " (install python3-matplotlib, or use --no-plots)";
  return outcome;
}

std::optional<fs::path> plot_script_beside(const fs::path& executable) {
  if (executable.empty()) return std::nullopt;
  const fs::path dir = executable.parent_path();
  for (const fs::path& candidate :
       {dir / PERRON_PYTHON_RELATIVE_DIR / "perron_plot.py", dir / "python" / "perron_plot.py"}) {
    std::error_code ec;
    if (fs::is_regular_file(candidate, ec)) return candidate.lexically_normal();
  }
  return std::nullopt;
}

}  // namespace perron
