// perron — command-line front end. The contract (subcommands, options, JSON shapes, exit codes)
// is documented in the README and used by scripts and tests; keep it stable. Each subcommand
// lives in its own file (cli.hpp); this file only dispatches and maps errors to exit codes.
#include <cstdio>
#include <iostream>
#include <vector>

#include "cli.hpp"
#include "perron/error.hpp"

namespace perron::cli {

void write_stdout(const std::string& text) {
  std::fwrite(text.data(), 1, text.size(), stdout);
  std::fflush(stdout);
}

}  // namespace perron::cli

int main(int argc, char** argv) {
  using namespace perron::cli;
  CLI::App app{
      "perron: distributed multiconsensus control of battery energy storage fleets.\n"
      "Designs communication weights with a prescribed Perron (eigenvector-centrality) vector,\n"
      "analyses the closed loops and simulates the voltage, reactive-power and SoC controllers."};
  app.require_subcommand(1);
  app.set_version_flag("--version", "perron 0.1.0");
  const std::vector<Runner> runners = {add_simulate(app), add_weights(app),  add_centrality(app),
                                       add_analyze(app),  add_generate(app), add_bench(app)};
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForAllHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForVersion& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    std::cerr << "perron: error: " << e.what() << " (see perron --help)\n";
    return kExitInput;
  }
  try {
    for (const Runner& run : runners) {
      if (const int code = run(); code >= 0) return code;
    }
  } catch (const perron::InputError& e) {
    std::cerr << "perron: error: " << e.located() << "\n";
    return kExitInput;
  } catch (const perron::RunFailure& e) {
    std::cerr << "perron: error: " << e.located() << "\n";
    return kExitRuntime;
  } catch (const std::exception& e) {
    std::cerr << "perron: error: " << e.what() << "\n";
    return kExitRuntime;
  }
  return kExitInput;
}
