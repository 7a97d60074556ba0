#pragma once
// The hook between src/scenario.cc and src/scenario_communication.cc: the communication keys
// are taken out of the parsed TOML before the core reader sees it (so its lists of allowed
// keys stay as they are) and resolved once the agents are known.
#include <toml++/toml.h>

#include <optional>
#include <string>
#include <vector>

#include "perron/scenario_communication.hpp"

namespace perron::detail {

struct RawCommunication {
  std::optional<toml::table> communication;
  std::vector<toml::table> overrides;
  std::vector<toml::table> faults;
  std::optional<std::string> backup_leader;
  int backup_line = 0;
};

// Removes [communication], [[link_override]], [control] backup_leader and the fault [[event]]
// entries from `root`.
RawCommunication extract_communication(toml::table& root, const std::string& file);

// Validates and resolves them against the parsed scenario (agents, links, duration); sets
// scenario.communication. Throws InputError with FILE:LINE.
void resolve_communication(const RawCommunication& raw, Scenario& scenario);

}  // namespace perron::detail
