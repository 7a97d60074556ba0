#pragma once
// Reading graphs and per-node values from files. Every function throws InputError naming the
// file and line of the first problem.
#include <filesystem>
#include <span>
#include <string>
#include <vector>

#include "perron/graph.hpp"

namespace perron {

// Edge list CSV with header `source,target`; each row is a link on which `target` receives
// `source`'s state. Ids are arbitrary non-empty strings (no commas); node order is the order of
// first appearance. Errors: missing/invalid header, wrong field count, empty id, self-loop,
// duplicate link, empty file (no links).
Graph read_edge_csv(const std::filesystem::path& path);
Graph parse_edge_csv(std::string_view text, const std::string& file_name);

// Per-node values, CSV with header `node,value`. Every node of `graph` must appear exactly once
// with a finite value > 0 (the targets of weight design must be positive). Errors name unknown
// nodes, duplicates, missing nodes and bad numbers. Result is in graph node order.
std::vector<double> read_node_values(const std::filesystem::path& path, const Graph& graph);
std::vector<double> parse_node_values(std::string_view text, const std::string& file_name,
                                      const Graph& graph);

// Matrix Market coordinate file (pattern, real or integer; general, symmetric or
// skew-symmetric). Entry (r, c) is the link r -> c (row = sender, column = receiver, the
// usual adjacency convention of SNAP/SuiteSparse graph collections); values are ignored
// (the pattern is the graph), diagonal entries are dropped, duplicates are an error.
// Node ids are "1".."n".
Graph read_matrix_market(const std::filesystem::path& path);

// Reads by extension: ".mtx" -> Matrix Market, anything else -> edge CSV.
Graph read_graph(const std::filesystem::path& path);

// Writes `source,target` edge CSV / `node,value` CSV (atomically: temp file + rename).
void write_edge_csv(const std::filesystem::path& path, const Graph& graph);
void write_node_values(const std::filesystem::path& path, const Graph& graph,
                       std::span<const double> values);

}  // namespace perron
