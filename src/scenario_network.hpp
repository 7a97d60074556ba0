#pragma once
// The network tables of a scenario file (issue 7): [plant], [network], [[bus]], [[line]],
// [[load]], [[inverter]]. Private to the library: parse_scenario calls it once, after the
// agents and the links are read; see README "Network scenarios" for every key.
#include <toml++/toml.h>

#include "perron/scenario.hpp"

namespace perron {

// Fills s.plant and s.network (set whenever a [network] table is present, for either plant;
// the abstract plant ignores it, `perron powerflow` uses it). The network is converted to per
// unit and validated (network::Network); with the network plant every agent has exactly one
// inverter and the inverters are in the order of s.agents. Bad input: InputError with the
// FILE:LINE of the offending table (or of the case file's line).
void read_network_tables(const toml::table& root, Scenario& s);

}  // namespace perron
