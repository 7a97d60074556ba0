// perron — command-line front end. The contract (subcommands, options, JSON shapes, exit codes)
// is documented in the README and used by scripts and tests; keep it stable. Each subcommand
// lives in its own file (cli.hpp); this file only dispatches, checks what every numeric option
// must satisfy, and maps errors to exit codes.
#include <cerrno>
#include <cfloat>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <string>
#include <string_view>
#include <vector>

#include "cli.hpp"
#include "perron/error.hpp"

namespace perron::cli {

void write_stdout(const std::string& text) {
  std::fwrite(text.data(), 1, text.size(), stdout);
  std::fflush(stdout);
}

namespace {

// One error line on stderr. Every message passes through printable(): an id or a value from
// an input may hold control bytes, which must not break the one-line contract or reach a
// terminal as escape sequences.
void print_error(std::string_view message) {
  std::cerr << "perron: error: " << printable(message) << "\n";
}

// The checks CLI11 does not make on the raw text of a numeric option (CLI11 2.1 turns an empty
// value into 0 or the type's default, accepts "nan" and "inf", reads integers with strtoull
// base 0 so that "-1" wraps to 2^64 - 1, "2^64" saturates and "010" is octal). Returns the
// reason to refuse `text`, or "" when CLI11's own conversion may go on.
std::string refuse_float(const std::string& text) {
  if (text.empty()) return "empty value (a number is required)";
  errno = 0;
  char* end = nullptr;
  const double x = std::strtod(text.c_str(), &end);
  if (end != text.c_str() + text.size()) return "";  // not a number at all: CLI11 says so
  // A value that over- or underflows, or lands among the subnormals (|x| < DBL_MIN), cannot be
  // used in a quotient or a certificate without losing every significant digit.
  if (errno == ERANGE || (x != 0.0 && std::fabs(x) < DBL_MIN))
    return "'" + text +
           "' is outside the normal double range (0 or 2.2250738585072014e-308 <= |x| "
           "<= 1.7976931348623157e308)";
  if (!std::isfinite(x)) return "must be a finite number, got '" + text + "'";
  return "";
}

std::string refuse_integer(const std::string& text, bool is_unsigned) {
  if (text.empty()) return "empty value (an integer is required)";
  std::string_view digits = text;
  const bool negative = digits.front() == '-';
  if (negative || digits.front() == '+') digits.remove_prefix(1);
  const bool decimal = !digits.empty() &&
                       digits.find_first_not_of("0123456789") == std::string_view::npos &&
                       (digits.size() == 1 || digits.front() != '0');
  if (!decimal) return "'" + text + "' is not a decimal integer (digits, no leading zeros)";
  if (is_unsigned) {
    std::uint64_t v = 0;
    const auto r = std::from_chars(digits.data(), digits.data() + digits.size(), v);
    if (negative || r.ec != std::errc())
      return "'" + text + "' is out of range [0, 18446744073709551615]";
  } else {
    std::int64_t v = 0;
    const auto r =
        std::from_chars(text.data() + (text.front() == '+' ? 1 : 0), text.data() + text.size(), v);
    if (r.ec != std::errc())
      return "'" + text + "' is out of range [-9223372036854775808, 9223372036854775807]";
  }
  return "";  // CLI11 still refuses a value that does not fit a narrower integer type
}

// Adds the checks above to every numeric option of every subcommand, by the type CLI11 infers
// from the bound variable (FLOAT, INT, UINT; also for std::optional and std::vector of them),
// so that no subcommand has to repeat them and a new option gets them for free.
void guard_numeric_options(CLI::App& app) {
  for (CLI::App* sub : app.get_subcommands([](CLI::App*) { return true; })) {
    for (CLI::Option* opt : sub->get_options()) {
      const std::string type = opt->get_type_name();
      std::string (*check)(const std::string&) = nullptr;
      if (type.rfind("FLOAT", 0) == 0)
        check = refuse_float;
      else if (type.rfind("UINT", 0) == 0)
        check = [](const std::string& s) { return refuse_integer(s, true); };
      else if (type.rfind("INT", 0) == 0)
        check = [](const std::string& s) { return refuse_integer(s, false); };
      if (check) opt->check(CLI::Validator(check, ""));  // empty description: help unchanged
    }
  }
}

// The first argument names the subcommand. CLI11 reports an unknown one as "A subcommand is
// required"; name it instead.
std::string unknown_subcommand(CLI::App& app, int argc, char** argv) {
  if (argc < 2 || argv[1][0] == '-') return "";
  const std::string name = argv[1];
  for (CLI::App* sub : app.get_subcommands([](CLI::App*) { return true; }))
    if (sub->check_name(name)) return "";
  std::string names;
  for (CLI::App* sub : app.get_subcommands([](CLI::App*) { return true; }))
    names += (names.empty() ? "" : ", ") + sub->get_name();
  return "unknown subcommand '" + name + "' (one of: " + names + "; see perron --help)";
}

}  // namespace

}  // namespace perron::cli

int main(int argc, char** argv) {
  using namespace perron::cli;
  CLI::App app{
      "perron: distributed multiconsensus control of battery energy storage fleets.\n"
      "Designs communication weights with a prescribed Perron (eigenvector-centrality) vector,\n"
      "analyses the closed loops and simulates the voltage, reactive-power and SoC controllers."};
  app.require_subcommand(1);
  app.set_version_flag("--version", "perron 0.1.0");
  const std::vector<Runner> runners = {add_simulate(app),  add_weights(app),  add_centrality(app),
                                       add_analyze(app),   add_generate(app), add_bench(app),
                                       add_powerflow(app), add_keys(app),     add_agent(app),
                                       add_designer(app),  add_launch(app),   add_plant(app)};
  guard_numeric_options(app);
  if (const std::string why = unknown_subcommand(app, argc, argv); !why.empty()) {
    print_error(why);
    return kExitInput;
  }
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForAllHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForVersion& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    print_error(std::string(e.what()) + " (see perron --help)");
    return kExitInput;
  }
  try {
    for (const Runner& run : runners) {
      if (const int code = run(); code >= 0) return code;
    }
  } catch (const perron::InputError& e) {
    print_error(e.located());
    return kExitInput;
  } catch (const perron::RunFailure& e) {
    print_error(e.located());
    return kExitRuntime;
  } catch (const std::exception& e) {
    print_error(e.what());
    return kExitRuntime;
  }
  return kExitInput;
}
