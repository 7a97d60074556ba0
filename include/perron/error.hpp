#pragma once
// Bad input is reported by throwing InputError; the CLI prints it as one line
//   perron: error: FILE:LINE: message
// (file and line omitted where they have no meaning) and exits with code 2.
// Numerical outcomes (not converged, unstable) are never exceptions: they are values in the
// result objects of the functions that compute them.
#include <stdexcept>
#include <string>

namespace perron {

class InputError : public std::runtime_error {
 public:
  explicit InputError(const std::string& message, std::string file = {}, int line = 0)
      : std::runtime_error(message), file_(std::move(file)), line_(line) {}
  const std::string& file() const { return file_; }
  int line() const { return line_; }  // 0 when the message has no line
  // "FILE:LINE: message", "FILE: message" or "message".
  std::string located() const {
    std::string out;
    if (!file_.empty()) {
      out += file_;
      if (line_ > 0) out += ":" + std::to_string(line_);
      out += ": ";
    }
    return out + what();
  }

 private:
  std::string file_;
  int line_;
};

// A computation the caller needs did not succeed (e.g. a Perron root that did not converge, a
// linear solve that failed) and the operation cannot go on without it. The CLI prints it as one
// line and exits with code 1. Functions whose *result* is a numerical outcome report it as a
// value instead (converged = false, stable = false); this is for the cases where there is no
// honest value to return.
class NumericalFailure : public std::runtime_error {
 public:
  explicit NumericalFailure(const std::string& message, std::string file = {})
      : std::runtime_error(message), file_(std::move(file)) {}
  const std::string& file() const { return file_; }
  // "FILE: message" or "message".
  std::string located() const { return file_.empty() ? what() : file_ + ": " + what(); }

 private:
  std::string file_;
};

}  // namespace perron
