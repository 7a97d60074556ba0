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
// Tolerated: a UTF-8 BOM, CRLF line ends, blank lines anywhere, spaces/tabs around fields, a
// last line without '\n'. Line numbers in errors are 1-based physical lines. When several
// problems exist, the one on the earliest line is reported.
Graph read_edge_csv(const std::filesystem::path& path);
Graph parse_edge_csv(std::string_view text, const std::string& file_name);

// Per-node values, CSV with header `node,value`. Every node of `graph` must appear exactly once
// with a finite value > 0 (the targets of weight design must be positive). Errors name unknown
// nodes, duplicates, missing nodes and bad numbers. Result is in graph node order.
// Numbers are parsed with std::from_chars (locale-independent); a leading '+' is accepted.
// Same tolerances as the edge list (BOM, CRLF, blank lines, spaces around fields).
std::vector<double> read_node_values(const std::filesystem::path& path, const Graph& graph);
std::vector<double> parse_node_values(std::string_view text, const std::string& file_name,
                                      const Graph& graph);

// Matrix Market coordinate file (pattern, real or integer; general, symmetric or
// skew-symmetric). Entry (r, c) is the link r -> c (row = sender, column = receiver, the
// usual adjacency convention of SNAP/SuiteSparse graph collections); values are ignored
// (the pattern is the graph), diagonal entries are dropped, duplicates are an error.
// Node ids are "1".."n"; every one of the n agents exists, with or without links. Explicitly
// stored zeros are links too. For symmetric files, an entry (r, c) gives r -> c and c -> r, so
// a file that stores both triangles is reported as having duplicates. Indices must lie in
// [1, n] and the number of entries must match the size line.
Graph read_matrix_market(const std::filesystem::path& path);

// Reads by extension: ".mtx" -> Matrix Market, anything else -> edge CSV.
Graph read_graph(const std::filesystem::path& path);

// Writes `source,target` edge CSV / `node,value` CSV (atomically: temp file + rename).
// Links are written sender by sender (receivers ascending) and numbers in the shortest form
// that reads back to the same double, so equal inputs give equal bytes and values round-trip
// exactly. Reading an edge list back gives the same ids and links, but node order is the order
// of first appearance. Throws InputError (before touching the file) for an id the CSV reader
// would not give back unchanged (empty, containing ',' or a line break, or with leading or
// trailing whitespace), and write_edge_csv for an agent without links (an edge list cannot
// express it). write_node_values throws std::invalid_argument unless values.size() equals
// the number of agents.
void write_edge_csv(const std::filesystem::path& path, const Graph& graph);
void write_node_values(const std::filesystem::path& path, const Graph& graph,
                       std::span<const double> values);

}  // namespace perron
