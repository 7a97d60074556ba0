#pragma once
// Reading graphs and per-node values from files. Every function throws InputError naming the
// file and line of the first problem — also when the file does not fit in memory (std::bad_alloc
// and std::length_error never leave a reader) and for inputs that are not files (devices such as
// /dev/zero; see read_file in atomic_file.hpp for the size limit). Input text quoted in a message
// has its control bytes escaped (printable()) and is cut after 120 bytes.
#include <filesystem>
#include <span>
#include <string>
#include <vector>

#include "perron/graph.hpp"

namespace perron {

// Edge list CSV with header `source,target`; each row is a link on which `target` receives
// `source`'s state. Ids are arbitrary non-empty strings without commas or control characters
// (bytes < 0x20 and 0x7f: NUL, CR, tab, ESC, ... would break the CSV outputs and figures that
// name agents); node order is the order of first appearance. Errors: missing/invalid header,
// wrong field count, empty id, an id with a control character, self-loop, duplicate link, empty
// file (no links), more than 2^31 - 1 agents.
// Tolerated: a UTF-8 BOM, CRLF line ends, blank lines anywhere, spaces/tabs around fields, a
// last line without '\n'. Line numbers in errors are 1-based physical lines. When several
// problems exist, the one on the earliest line is reported.
Graph read_edge_csv(const std::filesystem::path& path);
Graph parse_edge_csv(std::string_view text, const std::string& file_name);

// Per-node values, CSV with header `node,value`. Ids with control characters are refused as in
// the edge list. Every node of `graph` must appear exactly once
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
// (the pattern is the graph) but must be finite numbers (NaN, infinities and overflowing
// literals are refused), diagonal entries are dropped, duplicates are an error.
// Node ids are "1".."n"; every one of the n agents exists, with or without links. Explicitly
// stored zeros are links too. For symmetric files, an entry (r, c) gives r -> c and c -> r, so
// a file that stores both triangles is reported as having duplicates. Indices must lie in
// [1, n] and the number of entries must match the size line. The size line is checked before
// anything is allocated for it: the entries must fit in the lines that follow, and n must not
// exceed twice the number of entries (every entry links two agents, so a larger n leaves agents
// that no entry can link — and would let a 4-line file ask for 10^8 agents).
Graph read_matrix_market(const std::filesystem::path& path);

// Reads by extension: ".mtx" -> Matrix Market, anything else -> edge CSV.
Graph read_graph(const std::filesystem::path& path);

// Writes `source,target` edge CSV / `node,value` CSV (atomically: temp file + rename).
// Links are written sender by sender (receivers ascending) and numbers in the shortest form
// that reads back to the same double, so equal inputs give equal bytes and values round-trip
// exactly. Reading an edge list back gives the same ids and links, but node order is the order
// of first appearance. Throws InputError (before touching the file) for an id the CSV reader
// would not give back unchanged (empty, containing ',' or a control character, or with leading
// or trailing whitespace), and write_edge_csv for an agent without links (an edge list cannot
// express it). write_node_values throws std::invalid_argument unless values.size() equals
// the number of agents.
// Failures to write the file are RunFailure (atomic_file.hpp).
void write_edge_csv(const std::filesystem::path& path, const Graph& graph);
void write_node_values(const std::filesystem::path& path, const Graph& graph,
                       std::span<const double> values);

}  // namespace perron
