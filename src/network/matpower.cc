#include "perron/network/matpower.hpp"

#include <fmt/core.h>

#include <cctype>
#include <charconv>
#include <cmath>
#include <fstream>
#include <limits>
#include <map>
#include <optional>
#include <sstream>
#include <vector>

#include "perron/error.hpp"

namespace perron::network {

namespace {

// ---- Lexer: MATLAB's surface syntax, as much as case files use. ----

enum class Tok { kNumber, kIdent, kString, kPunct, kNewline, kEnd };

struct Token {
  Tok kind;
  std::string text;
  double value = 0.0;
  int line = 0;
};

bool is_value(const Token& t) {
  return t.kind == Tok::kNumber || t.kind == Tok::kIdent || t.kind == Tok::kString ||
         (t.kind == Tok::kPunct && (t.text == ")" || t.text == "]" || t.text == "}"));
}

class Lexer {
 public:
  Lexer(const std::string& text, const std::string& name) : s_(text), name_(name) {}

  std::vector<Token> run() {
    std::vector<Token> out;
    while (pos_ < s_.size()) {
      const char c = s_[pos_];
      if (c == '\n') {
        out.push_back({Tok::kNewline, "\n", 0.0, line_});
        ++line_;
        ++pos_;
        space_before_ = true;
      } else if (c == ' ' || c == '\t' || c == '\r' || c == '\f' || c == '\v') {
        ++pos_;
        space_before_ = true;
      } else if (c == '%') {  // comment to the end of the line
        while (pos_ < s_.size() && s_[pos_] != '\n') ++pos_;
      } else if (s_.compare(pos_, 3, "...") == 0) {  // continuation: the line goes on
        while (pos_ < s_.size() && s_[pos_] != '\n') ++pos_;
        if (pos_ < s_.size()) {
          ++pos_;
          ++line_;
        }
        space_before_ = true;
      } else if (std::isdigit(static_cast<unsigned char>(c)) || (c == '.' && digit_at(pos_ + 1)) ||
                 ((c == '-' || c == '+') && signed_number_here(out))) {
        out.push_back(number());
        space_before_ = false;
      } else if (std::isalpha(static_cast<unsigned char>(c)) || c == '_') {
        const std::size_t start = pos_;
        while (pos_ < s_.size() &&
               (std::isalnum(static_cast<unsigned char>(s_[pos_])) || s_[pos_] == '_' ||
                (s_[pos_] == '.' && pos_ + 1 < s_.size() &&
                 (std::isalpha(static_cast<unsigned char>(s_[pos_ + 1])) || s_[pos_ + 1] == '_'))))
          ++pos_;
        out.push_back({Tok::kIdent, s_.substr(start, pos_ - start), 0.0, line_});
        space_before_ = false;
      } else if (c == '\'' && (out.empty() || !is_value(out.back()) || space_before_)) {
        const std::size_t start = ++pos_;
        while (pos_ < s_.size() && s_[pos_] != '\'' && s_[pos_] != '\n') ++pos_;
        if (pos_ >= s_.size() || s_[pos_] != '\'') {
          throw InputError("unterminated string", name_, line_);
        }
        out.push_back({Tok::kString, s_.substr(start, pos_ - start), 0.0, line_});
        ++pos_;
        space_before_ = false;
      } else {
        out.push_back({Tok::kPunct, std::string(1, c), 0.0, line_});
        ++pos_;
        space_before_ = false;
      }
    }
    out.push_back({Tok::kEnd, "", 0.0, line_});
    return out;
  }

 private:
  bool digit_at(std::size_t i) const {
    return i < s_.size() && std::isdigit(static_cast<unsigned char>(s_[i]));
  }
  // "-2" is one signed number where it starts an element: after a separator, an operator or a
  // blank ("[1 -2]" is two elements, as in MATLAB), and when a digit, '.' or "Inf" follows.
  bool signed_number_here(const std::vector<Token>& out) const {
    const bool starts = digit_at(pos_ + 1) ||
                        (pos_ + 2 < s_.size() && s_[pos_ + 1] == '.' && digit_at(pos_ + 2)) ||
                        s_.compare(pos_ + 1, 3, "Inf") == 0 || s_.compare(pos_ + 1, 3, "inf") == 0;
    return starts && (out.empty() || !is_value(out.back()) || space_before_);
  }

  Token number() {
    const std::size_t start = pos_;
    if (s_[pos_] == '-' || s_[pos_] == '+') ++pos_;
    if (s_.compare(pos_, 3, "Inf") == 0 || s_.compare(pos_, 3, "inf") == 0) {
      pos_ += 3;
      const double inf = std::numeric_limits<double>::infinity();
      return {Tok::kNumber, s_.substr(start, pos_ - start), s_[start] == '-' ? -inf : inf, line_};
    }
    while (pos_ < s_.size() &&
           (std::isdigit(static_cast<unsigned char>(s_[pos_])) || s_[pos_] == '.'))
      ++pos_;
    if (pos_ < s_.size() && (s_[pos_] == 'e' || s_[pos_] == 'E')) {
      std::size_t e = pos_ + 1;
      if (e < s_.size() && (s_[e] == '+' || s_[e] == '-')) ++e;
      if (digit_at(e)) {
        pos_ = e;
        while (digit_at(pos_)) ++pos_;
      }
    }
    std::string text = s_.substr(start, pos_ - start);
    const char* first = text.data() + (text[0] == '+' ? 1 : 0);
    double v = 0.0;
    const auto [ptr, ec] = std::from_chars(first, text.data() + text.size(), v);
    if (ec != std::errc() || ptr != text.data() + text.size()) {
      throw InputError(fmt::format("malformed number '{}'", printable(text)), name_, line_);
    }
    // A number glued to letters ("1x2") is not a number.
    if (pos_ < s_.size() &&
        (std::isalpha(static_cast<unsigned char>(s_[pos_])) || s_[pos_] == '_')) {
      throw InputError(
          fmt::format("malformed number '{}{}'", printable(text), printable(s_.substr(pos_, 1))),
          name_, line_);
    }
    return {Tok::kNumber, std::move(text), v, line_};
  }

  const std::string& s_;
  const std::string& name_;
  std::size_t pos_ = 0;
  int line_ = 1;
  bool space_before_ = true;
};

// ---- Statements ----

struct Row {
  std::vector<double> values;
  int line = 0;
};

struct Matrix {
  std::vector<Row> rows;
  int line = 0;  // of the assignment
};

struct CaseData {
  std::optional<double> base_mva;
  int base_mva_line = 0;
  std::map<std::string, Matrix> matrices;  // bus, gen, branch
  int first_code_line = 0;                 // first statement the reader cannot run (0: none)
  std::string first_code_text;
};

std::string describe(const Token& t) {
  if (t.kind == Tok::kNewline) return "end of line";
  if (t.kind == Tok::kEnd) return "end of file";
  return "'" + printable(t.text) + "'";
}

// The rows of a matrix literal: tokens strictly between '[' and ']'.
Matrix parse_matrix(const std::vector<Token>& toks, std::size_t begin, std::size_t end,
                    const std::string& what, const std::string& name) {
  Matrix m;
  m.line = toks[begin].line;
  Row row;
  const auto finish_row = [&]() {
    if (!row.values.empty()) {
      if (!m.rows.empty() && row.values.size() != m.rows.front().values.size()) {
        throw InputError(fmt::format("{} row has {} columns, the first row has {}", what,
                                     row.values.size(), m.rows.front().values.size()),
                         name, row.line);
      }
      m.rows.push_back(std::move(row));
    }
    row = Row{};
  };
  for (std::size_t k = begin; k < end; ++k) {
    const Token& t = toks[k];
    if (t.kind == Tok::kNumber) {
      if (row.values.empty()) row.line = t.line;
      row.values.push_back(t.value);
    } else if (t.kind == Tok::kNewline || (t.kind == Tok::kPunct && t.text == ";")) {
      finish_row();
    } else if (t.kind == Tok::kPunct && t.text == ",") {
      continue;
    } else if (t.kind == Tok::kIdent && (t.text == "Inf" || t.text == "inf")) {
      if (row.values.empty()) row.line = t.line;
      row.values.push_back(std::numeric_limits<double>::infinity());
    } else {
      throw InputError(
          fmt::format("unexpected {} in {} (only numbers are supported)", describe(t), what), name,
          t.line);
    }
  }
  finish_row();
  return m;
}

CaseData parse_statements(const std::vector<Token>& toks, const std::string& name) {
  CaseData data;
  std::size_t k = 0;
  while (toks[k].kind != Tok::kEnd) {
    // One statement: up to ';', ',' or a new line outside brackets.
    const std::size_t begin = k;
    int depth = 0;
    int open_line = toks[k].line;
    for (; toks[k].kind != Tok::kEnd; ++k) {
      const Token& t = toks[k];
      if (t.kind == Tok::kPunct && (t.text == "[" || t.text == "(" || t.text == "{")) {
        if (depth == 0) open_line = t.line;
        ++depth;
      } else if (t.kind == Tok::kPunct && (t.text == "]" || t.text == ")" || t.text == "}")) {
        if (--depth < 0) throw InputError(fmt::format("unmatched '{}'", t.text), name, t.line);
      } else if (depth == 0 && (t.kind == Tok::kNewline ||
                                (t.kind == Tok::kPunct && (t.text == ";" || t.text == ",")))) {
        break;
      }
    }
    if (depth > 0) {
      throw InputError("bracket opened here is never closed", name, open_line);
    }
    const std::size_t end = k;  // one past the statement
    if (toks[k].kind != Tok::kEnd) ++k;
    if (begin == end) continue;
    const Token& head = toks[begin];
    if (head.kind == Tok::kIdent &&
        (head.text == "function" || head.text == "end" || head.text == "return")) {
      continue;
    }
    const bool assignment = head.kind == Tok::kIdent && end - begin >= 3 &&
                            toks[begin + 1].kind == Tok::kPunct && toks[begin + 1].text == "=" &&
                            head.text.rfind("mpc.", 0) == 0;
    const auto code = [&]() {
      if (data.first_code_line == 0) {
        data.first_code_line = head.line;
        data.first_code_text = head.text;
      }
    };
    if (!assignment) {
      code();
      continue;
    }
    const std::string field = head.text.substr(4);
    const Token& rhs = toks[begin + 2];
    if (field == "baseMVA") {
      if (end - begin != 3 || rhs.kind != Tok::kNumber) {
        throw InputError("mpc.baseMVA must be one number", name, head.line);
      }
      data.base_mva = rhs.value;
      data.base_mva_line = head.line;
    } else if (field == "version") {
      if (rhs.kind != Tok::kString || end - begin != 3) {
        throw InputError("mpc.version must be a string such as '2'", name, head.line);
      }
      if (rhs.text != "2") {
        throw InputError(
            fmt::format("MATPOWER case format version '{}' is not supported (only '2')",
                        printable(rhs.text)),
            name, head.line);
      }
    } else if (rhs.kind == Tok::kPunct && rhs.text == "[" && toks[end - 1].kind == Tok::kPunct &&
               toks[end - 1].text == "]") {
      if (field == "bus" || field == "gen" || field == "branch") {
        if (data.matrices.count(field)) {
          throw InputError(fmt::format("mpc.{} is assigned twice", field), name, head.line);
        }
        data.matrices[field] = parse_matrix(toks, begin + 3, end - 1, "mpc." + field, name);
        data.matrices[field].line = head.line;
      }
      // Other data matrices (gencost, areas, ...) are not needed by the power flow.
    } else if (rhs.kind == Tok::kPunct && rhs.text == "{") {
      // Cell arrays (bus_name, ...) are data the power flow does not need.
    } else {
      code();
    }
  }
  return data;
}

// ---- Conversion into a Network ----

bool is_integer(double v) { return std::isfinite(v) && v == std::floor(v); }

std::string num(double v) { return fmt::format("{}", v); }

Network build(const CaseData& data, const std::string& name, const MatpowerOptions& options) {
  const MatpowerUnits units = options.units.value_or(MatpowerUnits::kPu);
  if (data.first_code_line > 0 && !options.units) {
    throw InputError(
        fmt::format("'{}' starts a statement the reader does not run (MATLAB code, e.g. a unit "
                    "conversion): declare the file's units with --units pu or --units ohm-kw",
                    printable(data.first_code_text)),
        name, data.first_code_line);
  }
  if (!data.base_mva) throw InputError("no mpc.baseMVA in the case file", name);
  for (const char* m : {"bus", "branch"}) {
    if (!data.matrices.count(m) || data.matrices.at(m).rows.empty()) {
      throw InputError(fmt::format("no mpc.{} matrix (or it is empty) in the case file", m), name);
    }
  }
  const double base_mva = *data.base_mva;
  if (!(std::isfinite(base_mva) && base_mva > 0.0)) {
    throw InputError(fmt::format("mpc.baseMVA must be positive (got {})", base_mva), name,
                     data.base_mva_line);
  }
  // kW (ohm-kw) or MW (pu) to p.u.
  const double power_scale = units == MatpowerUnits::kOhmKw ? 1000.0 * base_mva : base_mva;

  NetworkSpec spec;
  spec.source = name;
  spec.base_mva = base_mva;
  spec.frequency_hz = options.frequency_hz;
  spec.mode = NetworkMode::kGridConnected;
  std::map<long long, int> bus_index;
  std::vector<int> bus_type;
  std::vector<double> bus_vm, bus_va;
  const Matrix& bus = data.matrices.at("bus");
  if (bus.rows.front().values.size() < 13) {
    throw InputError(fmt::format("mpc.bus has {} columns, MATPOWER's bus table needs 13",
                                 bus.rows.front().values.size()),
                     name, bus.rows.front().line);
  }
  for (const Row& r : bus.rows) {
    const auto& v = r.values;
    if (!is_integer(v[0]) || v[0] < 1) {
      throw InputError(fmt::format("bus number must be a positive integer (got {})", num(v[0])),
                       name, r.line);
    }
    const auto number = static_cast<long long>(v[0]);
    const std::string id = std::to_string(number);
    if (!bus_index.emplace(number, static_cast<int>(spec.buses.size())).second) {
      throw InputError(fmt::format("bus {} appears twice", id), name, r.line);
    }
    const double type = v[1];
    if (type != 1 && type != 2 && type != 3) {
      throw InputError(fmt::format("bus {}: type {} is not supported (1 = PQ, 3 = reference; "
                                   "isolated buses must be removed)",
                                   id, num(type)),
                       name, r.line);
    }
    if (type == 3) {
      if (spec.slack >= 0) {
        throw InputError(fmt::format("bus {} is a second reference bus (bus {} is the first)", id,
                                     spec.buses[spec.slack].id),
                         name, r.line);
      }
      spec.slack = static_cast<int>(spec.buses.size());
    }
    for (int c : {2, 3, 4, 5, 7, 8}) {
      if (!std::isfinite(v[c])) {
        throw InputError(fmt::format("bus {}: column {} is not finite", id, c + 1), name, r.line);
      }
    }
    Bus b;
    b.id = id;
    b.base_kv = v[9];
    b.where = {name, r.line};
    const int i = static_cast<int>(spec.buses.size());
    spec.buses.push_back(b);
    bus_type.push_back(static_cast<int>(type));
    bus_vm.push_back(v[7]);
    bus_va.push_back(v[8]);
    if (v[2] != 0.0 || v[3] != 0.0) {
      Load d;
      d.bus = i;
      d.p = v[2] / power_scale;
      d.q = v[3] / power_scale;
      d.model = LoadModel::kPower;
      d.where = {name, r.line};
      spec.loads.push_back(d);
    }
    if (v[4] != 0.0 || v[5] != 0.0) {  // shunt G + jB consumes G - jB at V = 1
      Load d;
      d.bus = i;
      d.p = v[4] / power_scale;
      d.q = -v[5] / power_scale;
      d.model = LoadModel::kImpedance;
      d.where = {name, r.line};
      spec.loads.push_back(d);
    }
  }
  if (spec.slack < 0) {
    throw InputError("no reference bus (type 3) in mpc.bus: a grid-connected case needs one", name,
                     bus.line);
  }
  spec.slack_vm = bus_vm[spec.slack];
  spec.slack_va_deg = bus_va[spec.slack];

  if (data.matrices.count("gen")) {
    const Matrix& gen = data.matrices.at("gen");
    bool slack_voltage_set = false;
    for (const Row& r : gen.rows) {
      const auto& v = r.values;
      if (v.size() < 8) {
        throw InputError(fmt::format("mpc.gen has {} columns, MATPOWER's gen table needs at "
                                     "least 10",
                                     v.size()),
                         name, r.line);
      }
      if (!(v[7] > 0.0)) continue;  // out of service
      const auto it =
          is_integer(v[0]) ? bus_index.find(static_cast<long long>(v[0])) : bus_index.end();
      if (it == bus_index.end()) {
        throw InputError(fmt::format("generator at unknown bus {}", num(v[0])), name, r.line);
      }
      if (it->second != spec.slack) {
        throw InputError(
            fmt::format("generator at bus {}: only the reference bus may have a generator in "
                        "service (PV buses are not supported yet)",
                        spec.buses[it->second].id),
            name, r.line);
      }
      if (!slack_voltage_set) {  // MATPOWER: the generator's Vg sets the reference voltage
        spec.slack_vm = v[5];
        slack_voltage_set = true;
      }
    }
  }
  for (std::size_t i = 0; i < spec.buses.size(); ++i) {
    if (bus_type[i] == 2) {
      // A PV bus with no generator in service is a PQ bus (MATPOWER does the same).
      bus_type[i] = 1;
    }
  }

  const Matrix& branch = data.matrices.at("branch");
  if (branch.rows.front().values.size() < 11) {
    throw InputError(fmt::format("mpc.branch has {} columns, MATPOWER's branch table needs 13",
                                 branch.rows.front().values.size()),
                     name, branch.rows.front().line);
  }
  for (const Row& r : branch.rows) {
    const auto& v = r.values;
    if (!(v[10] > 0.0)) continue;  // out of service (e.g. a tie switch left open)
    const auto find = [&](double number) {
      const auto it =
          is_integer(number) ? bus_index.find(static_cast<long long>(number)) : bus_index.end();
      if (it == bus_index.end()) {
        throw InputError(
            fmt::format("branch {} -> {}: unknown bus {}", num(v[0]), num(v[1]), num(number)), name,
            r.line);
      }
      return it->second;
    };
    Line l;
    l.from = find(v[0]);
    l.to = find(v[1]);
    l.where = {name, r.line};
    if ((v[8] != 0.0 && v[8] != 1.0) || v[9] != 0.0) {
      throw InputError(fmt::format("branch {} -> {}: transformer taps (ratio {}, angle {}) are not "
                                   "supported yet",
                                   num(v[0]), num(v[1]), num(v[8]), num(v[9])),
                       name, r.line);
    }
    l.r = v[2];
    l.x = v[3];
    l.b = v[4];
    if (units == MatpowerUnits::kOhmKw) {
      const double kv_from = spec.buses[l.from].base_kv, kv_to = spec.buses[l.to].base_kv;
      if (kv_from != kv_to) {
        throw InputError(fmt::format("branch {} -> {}: buses have different baseKV ({} and {}); "
                                     "a line in ohms needs one voltage base",
                                     num(v[0]), num(v[1]), kv_from, kv_to),
                         name, r.line);
      }
      if (kv_from > 0.0) {
        // Z_base = V_base^2 / S_base, ohm with kV and MVA.
        const double z_base = kv_from * kv_from / base_mva;
        l.r /= z_base;
        l.x /= z_base;
        l.b *= z_base;
      }  // baseKV <= 0 is reported by the Network's validation, naming the bus
    }
    spec.lines.push_back(l);
  }
  return Network(std::move(spec));
}

}  // namespace

MatpowerUnits parse_matpower_units(const std::string& text) {
  if (text == "pu") return MatpowerUnits::kPu;
  if (text == "ohm-kw") return MatpowerUnits::kOhmKw;
  throw InputError(fmt::format("units must be \"pu\" or \"ohm-kw\" (got \"{}\")", printable(text)));
}

void MatpowerOptions::validate() const {
  if (!(std::isfinite(frequency_hz) && frequency_hz > 0.0)) {
    throw InputError(fmt::format("frequency must be positive (got {} Hz)", frequency_hz));
  }
}

Network parse_matpower(const std::string& text, const std::string& name,
                       const MatpowerOptions& options) {
  options.validate();
  const std::vector<Token> toks = Lexer(text, name).run();
  const CaseData data = parse_statements(toks, name);
  return build(data, name, options);
}

Network read_matpower(const std::string& path, const MatpowerOptions& options) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError("cannot open the case file", path);
  std::ostringstream ss;
  ss << in.rdbuf();
  return parse_matpower(ss.str(), path, options);
}

}  // namespace perron::network
