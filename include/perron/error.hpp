#pragma once
// Bad input is reported by throwing InputError; the CLI prints it as one line
//   perron: error: FILE:LINE: message
// (file and line omitted where they have no meaning) and exits with code 2.
// Numerical outcomes (not converged, unstable) are never exceptions: they are values in the
// result objects of the functions that compute them.
#include <charconv>
#include <cmath>
#include <cstdio>
#include <stdexcept>
#include <string>
#include <string_view>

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

// A numerical or run-time failure that is not the input's fault: a computation the caller
// needs did not succeed (a Perron root that did not converge, a linear solve that failed) and
// the operation cannot go on without it, or the environment refused (an output that cannot be
// written). The CLI prints it as one line and exits with code 1. Functions whose *result* is a
// numerical outcome report it as a value instead (converged = false, stable = false); this is
// for the cases where there is no honest value to return.
class RunFailure : public std::runtime_error {
 public:
  explicit RunFailure(const std::string& message, std::string file = {})
      : std::runtime_error(message), file_(std::move(file)) {}
  const std::string& file() const { return file_; }
  // "FILE: message" or "message".
  std::string located() const { return file_.empty() ? what() : file_ + ": " + what(); }

 private:
  std::string file_;
};

// `text` with every control byte (< 0x20, 0x7f) written as \xNN, so that an id or a line
// from an input can be quoted in a one-line message without breaking the line or sending
// escape sequences to a terminal.
inline std::string printable(std::string_view text) {
  std::string out;
  out.reserve(text.size());
  for (const char c : text) {
    const auto u = static_cast<unsigned char>(c);
    if (u < 0x20 || u == 0x7f) {
      char buf[5];
      std::snprintf(buf, sizeof buf, "\\x%02x", u);
      out += buf;
    } else {
      out += c;
    }
  }
  return out;
}

// The shortest decimal form that reads back to the same double ("0.1", "1e-320", "inf").
inline std::string format_number(double value) {
  char buf[32];
  const auto result = std::to_chars(buf, buf + sizeof buf, value);
  return std::string(buf, result.ptr);
}

// The one check (and message shape) for a parameter that must be a finite positive number:
// throws InputError("WHAT must be finite and > 0, got VALUE").
inline void require_positive(double value, std::string_view what) {
  if (!std::isfinite(value) || !(value > 0.0)) {
    throw InputError(std::string(what) + " must be finite and > 0, got " + format_number(value));
  }
}

}  // namespace perron
