// perron keys: CurveZMQ key pairs for a fleet (the designer and every agent) or one identity.
#include <filesystem>
#include <iostream>

#include "cli.hpp"
#include "perron/error.hpp"
#include "perron/runtime/fleet.hpp"
#include "perron/runtime/zmq_transport.hpp"

namespace perron::cli {

namespace {
struct KeysArgs {
  std::string fleet, out, id;
  bool force = false;
};
}  // namespace

Runner add_keys(CLI::App& app) {
  auto args = std::make_shared<KeysArgs>();
  auto* cmd = app.add_subcommand("keys", "Write CurveZMQ key pairs (ID.key, ID.secret mode 0600)");
  cmd->add_option("--fleet", args->fleet, "Fleet TOML: a pair for the designer and every agent");
  cmd->add_option("--id", args->id, "One identity only (an agent id or 'designer')");
  cmd->add_option("--out", args->out, "Key directory (default: the fleet's [runtime] keys)");
  cmd->add_flag("--force", args->force, "Replace existing pairs");
  return [cmd, args]() -> int {
    if (!*cmd) return -1;
    namespace fs = std::filesystem;
    std::vector<std::string> names;
    fs::path dir = args->out;
    if (!args->fleet.empty()) {
      const runtime::Fleet fleet = runtime::load_fleet(args->fleet);
      if (dir.empty()) dir = fleet.keys_dir();
      if (args->id.empty()) {
        names.push_back(runtime::kDesignerName);
        for (const AgentSpec& a : fleet.scenario.agents) names.push_back(a.id);
      }
    }
    if (!args->id.empty()) names.push_back(args->id);
    if (names.empty()) throw InputError("give --fleet FLEET.toml and/or --id ID");
    if (dir.empty()) throw InputError("give --out DIR (no fleet file to take it from)");
    for (const std::string& name : names) {
      if (name.empty() || name.find('/') != std::string::npos || name.front() == '.')
        throw InputError("identity '" + printable(name) + "' cannot name a key file");
      if (!args->force && fs::exists(dir / (name + ".secret"))) {
        std::cerr << "perron: kept " << printable((dir / name).string()) << " (exists; --force)\n";
        continue;
      }
      runtime::write_key_pair(dir, name, runtime::generate_curve_keypair());
    }
    write_stdout(dir.string() + "\n");
    return 0;
  };
}

}  // namespace perron::cli
