#include "perron/graph_io.hpp"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <functional>
#include <limits>
#include <new>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <system_error>
#include <vector>

#include "perron/atomic_file.hpp"
#include "perron/error.hpp"

namespace perron {

namespace {

constexpr std::string_view kUtf8Bom = "\xEF\xBB\xBF";

bool is_space(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\v' || c == '\f'; }

std::string_view trim(std::string_view s) {
  while (!s.empty() && is_space(s.front())) s.remove_prefix(1);
  while (!s.empty() && is_space(s.back())) s.remove_suffix(1);
  return s;
}

// Walks a text buffer one physical line at a time. Line numbers are 1-based and count every
// '\n', so they match what an editor shows even when blank lines are skipped by the caller.
class LineReader {
 public:
  explicit LineReader(std::string_view text) : text_(text) {
    // Spreadsheet programs on Windows prefix CSV exports with a BOM; it is not part of the id.
    if (text_.substr(0, kUtf8Bom.size()) == kUtf8Bom) text_.remove_prefix(kUtf8Bom.size());
  }
  // Next line with trailing whitespace (including the '\r' of CRLF) removed; false at the end.
  bool next(std::string_view& line) {
    if (pos_ >= text_.size()) return false;
    const char* begin = text_.data() + pos_;
    const void* nl = std::memchr(begin, '\n', text_.size() - pos_);
    const std::size_t len =
        nl ? static_cast<std::size_t>(static_cast<const char*>(nl) - begin) : text_.size() - pos_;
    line = std::string_view(begin, len);
    while (!line.empty() && is_space(line.back())) line.remove_suffix(1);
    pos_ += len + 1;
    ++line_;
    return true;
  }
  // Skips blank lines; false at the end.
  bool next_nonblank(std::string_view& line) {
    while (next(line)) {
      if (!trim(line).empty()) return true;
    }
    return false;
  }
  int line_number() const { return line_; }
  // Number of '\n' left: an upper bound on the remaining lines, used to reserve memory once.
  std::size_t remaining_newlines() const {
    return static_cast<std::size_t>(
               std::count(text_.begin() + static_cast<std::ptrdiff_t>(pos_), text_.end(), '\n')) +
           1;
  }

 private:
  std::string_view text_;
  std::size_t pos_ = 0;
  int line_ = 0;
};

// Splits `line` at commas into at most `max` trimmed fields; returns the total field count
// (which may exceed `max`, so that the caller can say how many there were).
std::size_t split_csv(std::string_view line, std::string_view* fields, std::size_t max) {
  std::size_t count = 0;
  for (;;) {
    const std::size_t comma = line.find(',');
    const std::string_view field = line.substr(0, comma);
    if (count < max) fields[count] = trim(field);
    ++count;
    if (comma == std::string_view::npos) return count;
    line.remove_prefix(comma + 1);
  }
}

// Text from the input quoted for a one-line message: control bytes escaped (printable()), so
// that a NUL, CR or escape sequence in a file cannot break the line or reach a terminal raw,
// and cut after kQuoted bytes, so that a multi-gigabyte line without '\n' is not echoed whole.
std::string in_quotes(std::string_view s) {
  constexpr std::size_t kQuoted = 120;
  const bool cut = s.size() > kQuoted;
  // Built by append: `"'" + std::string(s)` trips a GCC 12 -Wrestrict false positive.
  std::string out;
  out += '\'';
  out += printable(s.substr(0, kQuoted));
  if (cut) out += "...";
  out += '\'';
  return out;
}

bool is_control(char c) {
  const auto u = static_cast<unsigned char>(c);
  return u < 0x20 || u == 0x7f;
}

// Position of the first control byte of `id` (NUL, CR, ESC, tab, ...), npos when there is none.
// Such ids cannot be written back to a CSV row, a column header or a figure legend unchanged.
std::size_t find_control(std::string_view id) {
  for (std::size_t i = 0; i < id.size(); ++i) {
    if (is_control(id[i])) return i;
  }
  return std::string_view::npos;
}

std::string control_message(std::string_view what, std::string_view id, std::size_t at) {
  return std::string(what) + " " + in_quotes(id) + " contains the control character " +
         printable(id.substr(at, 1)) + " (ids must be printable text)";
}

// std::bad_alloc and std::length_error never leave a reader: a file whose contents do not fit
// in memory is reported like any other input that cannot be used.
[[noreturn]] void throw_out_of_memory(const std::string& file_name, int line) {
  throw InputError("not enough memory for the graph in this file", file_name, line);
}

// Reads the first non-blank line and requires it to be `first,second`.
void expect_header(LineReader& reader, std::string_view first, std::string_view second,
                   const std::string& file_name, std::string_view what) {
  const std::string header = std::string(first) + "," + std::string(second);
  std::string_view line;
  if (!reader.next_nonblank(line)) {
    throw InputError(
        "empty file: expected the header '" + header + "' followed by " + std::string(what),
        file_name);
  }
  std::string_view fields[2];
  if (split_csv(line, fields, 2) != 2 || fields[0] != first || fields[1] != second) {
    throw InputError("expected the header '" + header + "', got " + in_quotes(trim(line)),
                     file_name, reader.line_number());
  }
}

// Open-addressing map from id (a view into the input text) to node index. The edge-list reader
// does two lookups per link, so at millions of links this is the hot loop, and its cost is
// cache misses, not instructions. Hence: a flat table (no heap node per id as in
// std::unordered_map), short ids stored inside the 32-byte slot so that a lookup usually
// touches one cache line, and prefetch() so that the caller can overlap the misses of the
// next few lookups.
class IdTable {
 public:
  IdTable() { rehash(1024); }

  static std::uint64_t hash(std::string_view id) { return std::hash<std::string_view>{}(id); }

  void prefetch(std::uint64_t h) const { __builtin_prefetch(&slots_[h & mask_]); }

  // Index of `id` (whose hash is `h`), inserting it as the next node when new.
  NodeIndex intern(std::string_view id, std::uint64_t h) {
    const auto tag = static_cast<std::uint32_t>(h >> 32);
    std::size_t pos = h & mask_;
    for (;; pos = (pos + 1) & mask_) {
      const Slot& slot = slots_[pos];
      if (slot.index < 0) break;
      if (slot.tag != tag) continue;
      const bool same =
          slot.length == kLongKey
              ? ids_[static_cast<std::size_t>(slot.index)] == id
              : slot.length == id.size() && std::memcmp(slot.key, id.data(), id.size()) == 0;
      if (same) return slot.index;
    }
    if (ids_.size() >= static_cast<std::size_t>(std::numeric_limits<NodeIndex>::max())) {
      throw std::length_error("too many agents");
    }
    const auto k = static_cast<NodeIndex>(ids_.size());
    ids_.push_back(id);
    hashes_.push_back(h);
    place(pos, k);
    // Load factor at most 1/2 keeps probe sequences short.
    if (ids_.size() * 2 > slots_.size()) rehash(slots_.size() * 2);
    return k;
  }

  std::vector<std::string> ids() const { return {ids_.begin(), ids_.end()}; }

 private:
  static constexpr std::size_t kInlineKey = 23;
  static constexpr std::uint8_t kLongKey = 0xFF;  // key too long to inline: compare with ids_
  struct Slot {
    NodeIndex index;    // -1 = empty
    std::uint32_t tag;  // high hash bits, rejects most non-matching slots without a compare
    std::uint8_t length;
    char key[kInlineKey];
  };
  static_assert(sizeof(Slot) == 32);

  void place(std::size_t pos, NodeIndex k) {
    Slot& slot = slots_[pos];
    const std::string_view id = ids_[static_cast<std::size_t>(k)];
    slot.index = k;
    slot.tag = static_cast<std::uint32_t>(hashes_[static_cast<std::size_t>(k)] >> 32);
    if (id.size() <= kInlineKey) {
      slot.length = static_cast<std::uint8_t>(id.size());
      std::memcpy(slot.key, id.data(), id.size());
    } else {
      slot.length = kLongKey;
    }
  }

  void rehash(std::size_t capacity) {
    slots_.assign(capacity, Slot{-1, 0, 0, {}});
    mask_ = capacity - 1;
    for (std::size_t k = 0; k < ids_.size(); ++k) {
      std::size_t pos = hashes_[k] & mask_;
      while (slots_[pos].index >= 0) pos = (pos + 1) & mask_;
      place(pos, static_cast<NodeIndex>(k));
    }
  }

  std::vector<std::string_view> ids_;
  std::vector<std::uint64_t> hashes_;  // so that rehashing does not reread the text
  std::vector<Slot> slots_;
  std::size_t mask_ = 0;
};

// Shortest decimal string that parses back to exactly `v` (std::to_chars without a precision).
void append_double(std::string& out, double v) {
  char buf[64];
  const auto res = std::to_chars(buf, buf + sizeof buf, v);
  out.append(buf, res.ptr);
}

// Ids that the CSV reader would not give back unchanged cannot be written.
void check_writable_id(const std::string& id, const std::filesystem::path& path) {
  const bool bad = id.empty() || id.find(',') != std::string::npos ||
                   find_control(id) != std::string::npos || is_space(id.front()) ||
                   is_space(id.back());
  if (bad) {
    throw InputError("agent id " + in_quotes(id) +
                         " cannot be written to CSV (empty, contains a comma or a control "
                         "character, or has leading/trailing whitespace)",
                     path.string());
  }
}

bool iequals(std::string_view a, std::string_view b) {
  return a.size() == b.size() && std::equal(a.begin(), a.end(), b.begin(), [](char x, char y) {
           return std::tolower(static_cast<unsigned char>(x)) ==
                  std::tolower(static_cast<unsigned char>(y));
         });
}

// Splits at runs of spaces/tabs into at most `max` tokens; returns the total token count.
std::size_t split_ws(std::string_view line, std::string_view* tokens, std::size_t max) {
  std::size_t count = 0;
  std::size_t i = 0;
  while (true) {
    while (i < line.size() && is_space(line[i])) ++i;
    if (i == line.size()) return count;
    const std::size_t start = i;
    while (i < line.size() && !is_space(line[i])) ++i;
    if (count < max) tokens[count] = line.substr(start, i - start);
    ++count;
  }
}

// Parses a whole token as a non-negative integer; false when it is not one or is too large.
bool parse_count(std::string_view token, long long& value) {
  const auto res = std::from_chars(token.data(), token.data() + token.size(), value);
  return res.ec == std::errc() && res.ptr == token.data() + token.size() && value >= 0;
}

// Strips one leading '+' (which std::from_chars rejects but spreadsheets and some writers
// emit); false when what is left starts with another sign.
bool strip_plus(std::string_view& token) {
  if (token.empty() || token.front() != '+') return true;
  token.remove_prefix(1);
  return token.empty() || (token.front() != '+' && token.front() != '-');
}

enum class NumberStatus { kOk, kBad, kOutOfRange };

// Parses a whole token as a double with std::from_chars (locale-independent, no allocation).
NumberStatus parse_double(std::string_view token, double& value) {
  if (!strip_plus(token) || token.empty()) return NumberStatus::kBad;
  const auto res = std::from_chars(token.data(), token.data() + token.size(), value);
  if (res.ptr != token.data() + token.size()) return NumberStatus::kBad;
  if (res.ec == std::errc::result_out_of_range) return NumberStatus::kOutOfRange;
  return res.ec == std::errc() ? NumberStatus::kOk : NumberStatus::kBad;
}

Graph parse_matrix_market(LineReader& reader, const std::string& file_name) {
  std::string_view line;
  // The banner must be the very first line (the format says so; no blank lines before it).
  if (!reader.next(line))
    throw InputError("empty file: expected a Matrix Market banner", file_name);
  std::string_view banner[5];
  if (split_ws(line, banner, 5) != 5 || !iequals(banner[0], "%%MatrixMarket") ||
      !iequals(banner[1], "matrix")) {
    throw InputError("expected the banner '%%MatrixMarket matrix coordinate <field> <symmetry>'",
                     file_name, 1);
  }
  if (!iequals(banner[2], "coordinate")) {
    throw InputError("unsupported Matrix Market format " + in_quotes(banner[2]) +
                         " (only 'coordinate', i.e. sparse, describes a graph)",
                     file_name, 1);
  }
  const std::string_view field = banner[3];
  const bool pattern = iequals(field, "pattern");
  if (!pattern && !iequals(field, "real") && !iequals(field, "integer")) {
    throw InputError("unsupported Matrix Market field " + in_quotes(field) +
                         " (expected pattern, real or integer)",
                     file_name, 1);
  }
  const std::string_view symmetry = banner[4];
  const bool general = iequals(symmetry, "general");
  if (!general && !iequals(symmetry, "symmetric") && !iequals(symmetry, "skew-symmetric")) {
    throw InputError("unsupported Matrix Market symmetry " + in_quotes(symmetry) +
                         " (expected general, symmetric or skew-symmetric)",
                     file_name, 1);
  }

  // Comments ('%') and blank lines, then the size line "rows cols entries".
  auto next_data_line = [&](std::string_view& out) {
    while (reader.next(out)) {
      const std::string_view t = trim(out);
      if (!t.empty() && t.front() != '%') {
        out = t;
        return true;
      }
    }
    return false;
  };
  if (!next_data_line(line))
    throw InputError("missing the size line 'rows cols entries'", file_name);
  std::string_view size_tokens[3];
  long long rows = 0, cols = 0, nnz = 0;
  if (split_ws(line, size_tokens, 3) != 3 || !parse_count(size_tokens[0], rows) ||
      !parse_count(size_tokens[1], cols) || !parse_count(size_tokens[2], nnz)) {
    throw InputError("expected the size line 'rows cols entries', got " + in_quotes(line),
                     file_name, reader.line_number());
  }
  if (rows != cols) {
    throw InputError("an adjacency matrix must be square, got " + std::to_string(rows) + " x " +
                         std::to_string(cols),
                     file_name, reader.line_number());
  }
  if (rows > std::numeric_limits<NodeIndex>::max()) {
    throw InputError("too many agents (" + std::to_string(rows) + ")", file_name,
                     reader.line_number());
  }
  // The size line is untrusted: check it against what the file can hold before allocating for
  // it, so that a 4-line file cannot ask for 10^8 agents. Each entry needs its own line, and an
  // entry touches two agents, so more than 2 * entries agents would leave some without a link.
  const std::size_t lines_left = reader.remaining_newlines();
  if (static_cast<unsigned long long>(nnz) > lines_left) {
    throw InputError("the size line announces " + std::to_string(nnz) + " entries, but only " +
                         std::to_string(lines_left) + " lines follow",
                     file_name, reader.line_number());
  }
  if (rows > 2 * nnz) {
    throw InputError("the size line declares " + std::to_string(rows) + " agents, but its " +
                         std::to_string(nnz) + " entries can link at most " +
                         std::to_string(2 * nnz) + " of them",
                     file_name, reader.line_number());
  }
  const auto n = static_cast<NodeIndex>(rows);

  const std::size_t tokens_per_entry = pattern ? 2 : 3;
  std::vector<Link> links;
  LinkOrigin origin{file_name, {}};
  const auto reserve = static_cast<std::size_t>(nnz);  // <= lines left, checked above
  links.reserve(general ? reserve : 2 * reserve);
  origin.lines.reserve(links.capacity());
  long long entries = 0;
  while (next_data_line(line)) {
    const int line_no = reader.line_number();
    if (++entries > nnz) {
      throw InputError(
          "more entries than the " + std::to_string(nnz) + " announced on the size line", file_name,
          line_no);
    }
    std::string_view tok[3];
    const std::size_t count = split_ws(line, tok, 3);
    if (count != tokens_per_entry) {
      throw InputError("expected " + std::to_string(tokens_per_entry) + " fields (" +
                           (pattern ? "row column" : "row column value") + "), got " +
                           std::to_string(count),
                       file_name, line_no);
    }
    long long r = 0, c = 0;
    for (int k = 0; k < 2; ++k) {
      long long& v = k == 0 ? r : c;
      if (!parse_count(tok[k], v) || v < 1 || v > rows) {
        throw InputError(std::string(k == 0 ? "row" : "column") + " index " + in_quotes(tok[k]) +
                             " out of range [1, " + std::to_string(rows) + "]",
                         file_name, line_no);
      }
    }
    // The value is ignored (the pattern is the graph), but a non-number, NaN or infinity means
    // a corrupt file or a matrix that is not a graph's.
    double value = 0.0;
    if (!pattern) {
      const NumberStatus status = parse_double(tok[2], value);
      if (status == NumberStatus::kBad)
        throw InputError("bad value " + in_quotes(tok[2]), file_name, line_no);
      if (status == NumberStatus::kOutOfRange || !std::isfinite(value)) {
        throw InputError("value " + in_quotes(tok[2]) + " is not a finite double", file_name,
                         line_no);
      }
    }
    // Agents do not receive their own state over a link; a stored diagonal (common in
    // SuiteSparse matrices) carries no graph information.
    if (r == c) continue;
    const auto source = static_cast<NodeIndex>(r - 1);
    const auto target = static_cast<NodeIndex>(c - 1);
    links.push_back({source, target});
    origin.lines.push_back(line_no);
    if (!general) {
      // Only one triangle is stored; the entry stands for both directions.
      links.push_back({target, source});
      origin.lines.push_back(line_no);
    }
  }
  if (entries < nnz) {
    throw InputError("the size line announces " + std::to_string(nnz) + " entries, found " +
                         std::to_string(entries),
                     file_name);
  }
  std::vector<std::string> ids(static_cast<std::size_t>(n));
  for (NodeIndex i = 0; i < n; ++i) ids[static_cast<std::size_t>(i)] = std::to_string(i + 1);
  return Graph::from_links(std::move(ids), links, origin);
}

Graph parse_edge_csv(LineReader& reader, const std::string& file_name) {
  expect_header(reader, "source", "target", file_name, "one link per line");

  IdTable table;
  std::vector<Link> links;
  LinkOrigin origin{file_name, {}};
  const std::size_t expected = reader.remaining_newlines();
  links.reserve(expected);
  origin.lines.reserve(expected);

  // Lines are tokenized kAhead lines before their ids are interned, so that the hash-table
  // slots they need are already being fetched. Interning still happens strictly in file order,
  // which is what defines node order.
  struct Pending {
    std::string_view source, target;
    std::uint64_t source_hash, target_hash;
    int line;
  };
  constexpr std::size_t kAhead = 16;
  Pending ring[kAhead];
  std::size_t head = 0, pending = 0;
  auto intern_oldest = [&] {
    const Pending& p = ring[head];
    NodeIndex s = 0, t = 0;
    try {
      s = table.intern(p.source, p.source_hash);
      t = table.intern(p.target, p.target_hash);
    } catch (const std::length_error&) {
      throw InputError("too many agents (the limit is " +
                           std::to_string(std::numeric_limits<NodeIndex>::max()) + ")",
                       file_name, p.line);
    }
    links.push_back({s, t});
    origin.lines.push_back(p.line);
    head = (head + 1) % kAhead;
    --pending;
  };
  // A syntax error on line L is only the first problem if the lines before it are a valid
  // graph (no self-loop or duplicate link); from_links on that prefix finds out.
  auto fail = [&](const std::string& message, int line_no) {
    while (pending) intern_oldest();
    if (!links.empty()) Graph::from_links(table.ids(), links, origin);
    throw InputError(message, file_name, line_no);
  };

  std::string_view line;
  while (reader.next(line)) {
    std::string_view fields[2];
    const std::size_t count = split_csv(line, fields, 2);
    if (count == 1 && fields[0].empty()) continue;  // blank line
    const int line_no = reader.line_number();
    if (count != 2) {
      fail("expected 2 fields (source,target), got " + std::to_string(count), line_no);
    }
    if (fields[0].empty() || fields[1].empty()) {
      fail(std::string("empty ") + (fields[0].empty() ? "source" : "target") + " id", line_no);
    }
    for (int k = 0; k < 2; ++k) {
      if (const std::size_t at = find_control(fields[k]); at != std::string_view::npos)
        fail(control_message(k == 0 ? "source id" : "target id", fields[k], at), line_no);
    }
    const std::uint64_t hs = IdTable::hash(fields[0]);
    const std::uint64_t ht = IdTable::hash(fields[1]);
    table.prefetch(hs);
    table.prefetch(ht);
    if (pending == kAhead) intern_oldest();
    ring[(head + pending) % kAhead] = {fields[0], fields[1], hs, ht, line_no};
    ++pending;
  }
  while (pending) intern_oldest();
  if (links.empty()) throw InputError("no links (the file has only the header)", file_name);
  return Graph::from_links(table.ids(), links, origin);
}

std::vector<double> parse_node_values(LineReader& reader, const std::string& file_name,
                                      const Graph& graph) {
  expect_header(reader, "node", "value", file_name, "one value per agent");

  const auto n = static_cast<std::size_t>(graph.num_nodes());
  std::vector<double> values(n, 0.0);
  std::vector<int> seen_on(n, 0);  // line where each node got its value; 0 = not yet
  std::string_view line;
  while (reader.next(line)) {
    std::string_view fields[2];
    const std::size_t count = split_csv(line, fields, 2);
    if (count == 1 && fields[0].empty()) continue;  // blank line
    const int line_no = reader.line_number();
    if (count != 2) {
      throw InputError("expected 2 fields (node,value), got " + std::to_string(count), file_name,
                       line_no);
    }
    const std::string_view id = fields[0];
    const std::string_view number = fields[1];
    if (id.empty()) throw InputError("empty node id", file_name, line_no);
    if (const std::size_t at = find_control(id); at != std::string_view::npos)
      throw InputError(control_message("node id", id, at), file_name, line_no);
    const std::optional<NodeIndex> node = graph.find(id);
    if (!node) throw InputError("unknown agent " + in_quotes(id), file_name, line_no);
    const auto i = static_cast<std::size_t>(*node);
    if (seen_on[i]) {
      throw InputError("duplicate value for agent " + in_quotes(id) + " (first given on line " +
                           std::to_string(seen_on[i]) + ")",
                       file_name, line_no);
    }
    double v = 0.0;
    switch (parse_double(number, v)) {
      case NumberStatus::kOk:
        break;
      case NumberStatus::kBad:
        throw InputError("bad number " + in_quotes(number) + " for agent " + in_quotes(id),
                         file_name, line_no);
      case NumberStatus::kOutOfRange:
        throw InputError("value " + in_quotes(number) + " for agent " + in_quotes(id) +
                             " is out of the range of a double",
                         file_name, line_no);
    }
    if (!std::isfinite(v) || !(v > 0.0)) {
      throw InputError(
          "value " + in_quotes(number) + " for agent " + in_quotes(id) + " must be finite and > 0",
          file_name, line_no);
    }
    values[i] = v;
    seen_on[i] = line_no;
  }
  std::size_t missing = 0;
  std::string names;
  constexpr std::size_t kNamed = 5;
  for (std::size_t i = 0; i < n; ++i) {
    if (seen_on[i]) continue;
    if (missing < kNamed)
      names += (missing ? ", " : "") + in_quotes(graph.id(static_cast<NodeIndex>(i)));
    ++missing;
  }
  if (missing) {
    if (missing > kNamed) names += ", ...";
    throw InputError("no value for " + std::to_string(missing) + " of " + std::to_string(n) +
                         " agents: " + names,
                     file_name);
  }
  return values;
}

// Runs a reader body on `text`, turning memory exhaustion into an InputError at the line reached.
template <typename Body>
auto guarded(std::string_view text, const std::string& file_name, Body&& body) {
  LineReader reader(text);
  try {
    return body(reader);
  } catch (const std::bad_alloc&) {
    throw_out_of_memory(file_name, reader.line_number());
  } catch (const std::length_error&) {
    throw_out_of_memory(file_name, reader.line_number());
  }
}

}  // namespace

Graph parse_edge_csv(std::string_view text, const std::string& file_name) {
  return guarded(text, file_name, [&](LineReader& r) { return parse_edge_csv(r, file_name); });
}

Graph read_edge_csv(const std::filesystem::path& path) {
  return parse_edge_csv(read_file(path), path.string());
}

std::vector<double> parse_node_values(std::string_view text, const std::string& file_name,
                                      const Graph& graph) {
  return guarded(text, file_name,
                 [&](LineReader& r) { return parse_node_values(r, file_name, graph); });
}

std::vector<double> read_node_values(const std::filesystem::path& path, const Graph& graph) {
  return parse_node_values(read_file(path), path.string(), graph);
}

Graph read_matrix_market(const std::filesystem::path& path) {
  const std::string file_name = path.string();
  return guarded(read_file(path), file_name,
                 [&](LineReader& r) { return parse_matrix_market(r, file_name); });
}

Graph read_graph(const std::filesystem::path& path) {
  if (iequals(path.extension().string(), ".mtx")) return read_matrix_market(path);
  return read_edge_csv(path);
}

void write_edge_csv(const std::filesystem::path& path, const Graph& graph) {
  for (const std::string& id : graph.ids()) check_writable_id(id, path);
  // Sender-major order (each agent's out-links together, receivers ascending): the rows read
  // like "who talks to whom" and depend only on the graph, so equal graphs give equal bytes.
  const TransposedPattern t = transpose(graph);
  const auto n = static_cast<std::size_t>(graph.num_nodes());
  // An edge list cannot express an agent without links; silently dropping it would change the
  // graph that is read back.
  for (std::size_t i = 0; i < n; ++i) {
    const auto node = static_cast<NodeIndex>(i);
    if (t.row_offsets[i] == t.row_offsets[i + 1] && graph.in_neighbours(node).empty()) {
      throw InputError("agent " + in_quotes(graph.id(node)) +
                           " has no links and cannot be written to an edge list",
                       path.string());
    }
  }
  std::string out = "source,target\n";
  for (std::size_t j = 0; j < n; ++j) {
    const std::string& source = graph.id(static_cast<NodeIndex>(j));
    for (auto k = t.row_offsets[j]; k < t.row_offsets[j + 1]; ++k) {
      out += source;
      out += ',';
      out += graph.id(t.out_neighbours[static_cast<std::size_t>(k)]);
      out += '\n';
    }
  }
  write_file_atomic(path, out);
}

void write_node_values(const std::filesystem::path& path, const Graph& graph,
                       std::span<const double> values) {
  if (values.size() != static_cast<std::size_t>(graph.num_nodes())) {
    throw std::invalid_argument("write_node_values: " + std::to_string(values.size()) +
                                " values for " + std::to_string(graph.num_nodes()) + " agents");
  }
  for (const std::string& id : graph.ids()) check_writable_id(id, path);
  std::string out = "node,value\n";
  for (std::size_t i = 0; i < values.size(); ++i) {
    out += graph.id(static_cast<NodeIndex>(i));
    out += ',';
    append_double(out, values[i]);
    out += '\n';
  }
  write_file_atomic(path, out);
}

}  // namespace perron
