#include "perron/runtime/plant_server.hpp"

#include <arpa/inet.h>
#include <fmt/core.h>
#include <modbus/modbus.h>
#include <netinet/in.h>
#include <sys/select.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <limits>

#include "perron/closed_loop.hpp"
#include "perron/error.hpp"
#include "perron/simulator.hpp"

namespace perron::runtime {

namespace ss = sunspec;
using Clock = std::chrono::steady_clock;

namespace {

Clock::duration seconds(double s) {
  return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
}

constexpr int kSelectTickMicroseconds = 50000;

// The registers an agent may write, as whole points (address, size): 704 WSet and VarSet, the
// vendor model's VnSet and StepAck. A write must cover whole points only.
struct WritablePoint {
  std::uint16_t address, size;
};
constexpr WritablePoint kWritable[] = {
    {ss::kControlsAddress + ss::controls::kWSet, 2},
    {ss::kControlsAddress + ss::controls::kVarSet, 2},
    {ss::kLockstepAddress + ss::lockstep::kVnSet, 2},
    {ss::kLockstepAddress + ss::lockstep::kStepAck, 4},
};

bool writable(int address, int count) {
  if (count < 1) return false;
  int covered = 0;
  for (const auto& p : kWritable) {
    const int lo = std::max<int>(address, p.address);
    const int hi = std::min<int>(address + count, p.address + p.size);
    if (hi <= lo) continue;
    if (hi - lo != p.size) return false;  // half of a multi-register point
    covered += p.size;
  }
  return covered == count;
}

int fit_whrtg_sf(double capacity_wh) {
  int sf = 0;
  while (std::isfinite(capacity_wh) && sf < ss::kMaxScaleFactor &&
         capacity_wh / std::pow(10.0, sf) > 65534.0)
    ++sf;
  return sf;
}

}  // namespace

void PlantServerOptions::validate() const {
  if (host.empty()) throw InputError("plant: host must not be empty");
  if (port_base < 0 || port_base > 65535)
    throw InputError(fmt::format("plant: port base must be in [0, 65535], got {}", port_base));
  require_positive(period, "plant: period");
  require_positive(duration, "plant: duration");
  require_positive(lock_step_timeout, "plant: lock_step_timeout");
  if (!std::isfinite(linger) || linger < 0.0)
    throw InputError("plant: linger must be finite and >= 0, got " + format_number(linger));
  if (max_connections < 1)
    throw InputError(fmt::format("plant: max_connections must be >= 1, got {}", max_connections));
  if (duration / period > 1e9)
    throw InputError(fmt::format("plant: duration / period must be <= 1e9, got {}",
                                 format_number(duration / period)));
  map.validate();
}

struct PlantServer::Agent {
  modbus_t* ctx = nullptr;
  int listen_fd = -1;
  std::vector<int> clients;
  modbus_mapping_t* mapping = nullptr;
  ss::MapSettings settings;
  ss::ClientScales scales;  // decoded from the agent's own map, so writes decode as clients encode
  SetPoints set;            // as written by the agent (the target of the current period)
  SetPoints from;           // where the set points stood at the start of the current period
  double dP = 0.0, dQ = 0.0;  // load offsets picked up by the primary droop
  std::uint64_t ack = 0;
  int connections = 0;          // open client connections (under mu_)
  bool ever_connected = false;  // (under mu_)

  std::span<std::uint16_t> registers() const { return {mapping->tab_registers, ss::kMapSize}; }
  ~Agent() {
    for (int fd : clients) ::close(fd);
    if (listen_fd >= 0) ::close(listen_fd);
    if (mapping) modbus_mapping_free(mapping);
    if (ctx) modbus_free(ctx);
  }
};

PlantServer::PlantServer(PlantSetup setup, PlantServerOptions options)
    : setup_(std::move(setup)), options_(std::move(options)) {
  options_.validate();
  if (!setup_.plant) throw InputError("plant: no plant model");
  const std::size_t n = static_cast<std::size_t>(setup_.plant->num_agents());
  if (n == 0) throw InputError("plant: the fleet has no agents");
  if (setup_.ids.size() != n || setup_.set_points.size() != n ||
      setup_.plant_state.size() != setup_.plant->state_size())
    throw InputError(
        fmt::format("plant: setup sizes (ids {}, set points {}, state {}) do not match "
                    "the plant ({} agents, state {})",
                    setup_.ids.size(), setup_.set_points.size(), setup_.plant_state.size(), n,
                    setup_.plant->state_size()));
  if (setup_.capacity_wh.empty()) setup_.capacity_wh.assign(n, NAN);
  if (setup_.capacity_wh.size() != n) throw InputError("plant: one capacity per agent expected");
  if (options_.port_base > 0 && options_.port_base + n - 1 > 65535)
    throw InputError(
        fmt::format("plant: port base {} + {} agents runs past port 65535", options_.port_base, n));
  for (const auto& sp : setup_.set_points)
    if (!std::isfinite(sp.vn) || !std::isfinite(sp.q) || !std::isfinite(sp.p))
      throw InputError("plant: initial set points must be finite");
  for (double x : setup_.plant_state)
    if (!std::isfinite(x)) throw InputError("plant: initial plant state must be finite");
  for (const auto& l : setup_.loads) {
    if (l.agent < 0 || static_cast<std::size_t>(l.agent) >= n)
      throw InputError(fmt::format("plant: load step for agent {} of {}", l.agent, n));
    if (!std::isfinite(l.time) || l.time < 0.0 || !std::isfinite(l.dP) || !std::isfinite(l.dQ))
      throw InputError("plant: load steps need a finite time >= 0 and finite dP, dQ");
  }
  std::stable_sort(setup_.loads.begin(), setup_.loads.end(),
                   [](const LoadStep& a, const LoadStep& b) { return a.time < b.time; });
  x_ = setup_.plant_state;
  for (std::size_t i = 0; i < n; ++i) {
    auto a = std::make_unique<Agent>();
    a->set = a->from = setup_.set_points[i];
    a->settings = options_.map;
    a->settings.serial = setup_.ids[i];
    a->settings.whrtg_sf = fit_whrtg_sf(setup_.capacity_wh[i]);
    agents_.push_back(std::move(a));
  }
  // Loads at t = 0 are part of the initial condition.
  while (next_load_ < setup_.loads.size() && setup_.loads[next_load_].time <= 0.0) {
    const LoadStep& l = setup_.loads[next_load_++];
    agents_[l.agent]->dP += l.dP;
    agents_[l.agent]->dQ += l.dQ;
  }
  step_ = options_.lock_step ? 1 : 0;
}

PlantServer::~PlantServer() {
  request_stop();
  if (started_ && !joined_) wait();
}

void PlantServer::start() {
  if (started_) throw RunFailure("plant: already started");
  const std::size_t n = agents_.size();
  for (std::size_t i = 0; i < n; ++i) {
    Agent& a = *agents_[i];
    const int port = options_.port_base == 0 ? 0 : options_.port_base + static_cast<int>(i);
    a.ctx = modbus_new_tcp(options_.host.c_str(), port);
    if (!a.ctx)
      throw RunFailure(fmt::format("plant: cannot create a Modbus server for {}:{}: {}",
                                   options_.host, port, modbus_strerror(errno)));
    // A request's remaining bytes must follow its first within 0.1 s, else the client is dropped.
    modbus_set_byte_timeout(a.ctx, 0, 100000);
    // libmodbus sleeps for the response timeout before it answers some malformed requests
    // (an illegal count: it flushes what may follow); under the plant's lock that would stall
    // every BESS, so keep it short.
    modbus_set_response_timeout(a.ctx, 0, 5000);
    modbus_set_indication_timeout(a.ctx, 0, 100000);
    a.listen_fd = modbus_tcp_listen(a.ctx, options_.max_connections);
    if (a.listen_fd < 0)
      throw RunFailure(fmt::format("plant: cannot listen on {}:{} (agent {}): {}", options_.host,
                                   port, printable(setup_.ids[i]), modbus_strerror(errno)));
    sockaddr_in addr{};
    socklen_t len = sizeof addr;
    ::getsockname(a.listen_fd, reinterpret_cast<sockaddr*>(&addr), &len);
    ports_.push_back(ntohs(addr.sin_port));
    a.mapping = modbus_mapping_new_start_address(0, 0, 0, 0, ss::kBaseAddress, ss::kMapSize, 0, 0);
    if (!a.mapping) throw RunFailure("plant: cannot allocate the register map");
    ss::DeviceImage image;
    image.set_points = a.set;
    image.capacity_wh = setup_.capacity_wh[i];
    image.lock_step = options_.lock_step;
    const auto map = ss::encode_map(image, a.settings);
    std::copy(map.begin(), map.end(), a.mapping->tab_registers);
    const auto regs = a.registers();
    const auto model = [&](std::uint16_t address, std::uint16_t length) {
      return std::span<const std::uint16_t>(regs).subspan(address - ss::kBaseAddress, length + 2u);
    };
    a.scales = ss::decode_scales(model(ss::kMeasurementAddress, ss::measurement::kLength),
                                 model(ss::kControlsAddress, ss::controls::kLength),
                                 model(ss::kBatteryAddress, ss::battery::kLength),
                                 model(ss::kLockstepAddress, ss::lockstep::kLength));
  }
  {
    std::lock_guard lock(mu_);
    publish();
    record();
  }
  started_ = true;
  running_ = static_cast<int>(n) + 1;
  plant_thread_ = std::thread([this] { run_plant(); });
  for (std::size_t i = 0; i < n; ++i) threads_.emplace_back([this, i] { serve(i); });
}

void PlantServer::request_stop() {
  stop_ = true;
  cv_.notify_all();
}

void PlantServer::thread_done() {
  std::lock_guard lock(finished_mu_);
  if (--running_ == 0) finished_cv_.notify_all();
}

bool PlantServer::wait_for(double s) {
  std::unique_lock lock(finished_mu_);
  return finished_cv_.wait_for(lock, seconds(s), [&] { return running_ == 0; });
}

PlantOutcome PlantServer::wait() {
  if (started_ && !joined_) {
    if (plant_thread_.joinable()) plant_thread_.join();
    for (auto& t : threads_) t.join();
    joined_ = true;
  }
  std::lock_guard lock(mu_);
  return outcome_;
}

std::uint64_t PlantServer::step() const {
  std::lock_guard lock(mu_);
  return step_;
}
double PlantServer::plant_time() const {
  std::lock_guard lock(mu_);
  return time_;
}

std::vector<SetPoints> PlantServer::effective_set_points() const {
  std::vector<SetPoints> u(agents_.size());
  for (std::size_t i = 0; i < agents_.size(); ++i) {
    const Agent& a = *agents_[i];
    u[i] = {a.set.vn, a.set.q + a.dQ, a.set.p + a.dP};
  }
  return u;
}

// Lock-step over the agents present: an agent that has connected once and has no connection
// now (its process died) is not waited for, its device holds its last set points (as an
// inverter does); when it reconnects it is waited for again. Before its first connection an
// agent is waited for, so that the run starts with the whole fleet; with no agent connected the
// plant waits.
bool PlantServer::all_acknowledged() const {
  bool acknowledged = true, excused = true, present = false;
  for (const auto& a : agents_) {
    acknowledged = acknowledged && a->ack >= step_;
    excused = excused && (a->ack >= step_ || (a->ever_connected && a->connections == 0));
    present = present || a->connections > 0;
  }
  // With every agent gone there is nobody to step for: wait (bounded by lock_step_timeout).
  return acknowledged || (excused && present);
}

void PlantServer::connections_changed(std::size_t i, int delta) {
  std::lock_guard lock(mu_);
  Agent& a = *agents_[i];
  a.connections += delta;
  if (delta > 0) a.ever_connected = true;
  cv_.notify_all();
}

// One period [t_k, t_k + h]. The set points go from u_from (where the last period left them)
// to u_to (the last ones written): linearly over the period when options_.ramp (the agent-level
// simulator's zero-order hold on the rates, sp(t) = sp_k + r_k (t - t_k)), at once otherwise.
// The load offsets d(t) add on top; the integration is split at every load step. Classical RK4
// on dx/dt = f(x, u(t) + d): for the abstract plant f does not depend on x and is linear in t
// within a segment, so RK4 is exact there.
void PlantServer::advance(double h) {
  const std::size_t n = agents_.size();
  const double t_k = time_;
  const double t_end = output_grid_time(static_cast<long>(steps_ + 1), h);
  const double tol = 1e-9 * h;
  const std::size_t m = x_.size();
  std::vector<double> k1(m), k2(m), k3(m), k4(m), tmp(m);
  std::vector<SetPoints> u(n);
  const auto inputs = [&](double t) -> const std::vector<SetPoints>& {
    const double w = options_.ramp ? std::clamp((t - t_k) / h, 0.0, 1.0) : 1.0;
    for (std::size_t i = 0; i < n; ++i) {
      const Agent& a = *agents_[i];
      u[i] = {a.from.vn + w * (a.set.vn - a.from.vn), a.from.q + w * (a.set.q - a.from.q) + a.dQ,
              a.from.p + w * (a.set.p - a.from.p) + a.dP};
    }
    return u;
  };
  const auto rk4 = [&](double t0, double dt) {
    if (!(dt > 0.0) || m == 0) return;
    setup_.plant->derivative(x_, inputs(t0), k1);
    for (std::size_t j = 0; j < m; ++j) tmp[j] = x_[j] + 0.5 * dt * k1[j];
    setup_.plant->derivative(tmp, inputs(t0 + 0.5 * dt), k2);
    for (std::size_t j = 0; j < m; ++j) tmp[j] = x_[j] + 0.5 * dt * k2[j];
    setup_.plant->derivative(tmp, inputs(t0 + 0.5 * dt), k3);
    for (std::size_t j = 0; j < m; ++j) tmp[j] = x_[j] + dt * k3[j];
    setup_.plant->derivative(tmp, inputs(t0 + dt), k4);
    for (std::size_t j = 0; j < m; ++j)
      x_[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
  };
  double t = t_k;
  // An event at t_end is applied before publishing, so the step at t_end shows the state after
  // it (as the simulator's output rows do).
  while (next_load_ < setup_.loads.size() && setup_.loads[next_load_].time <= t_end + tol) {
    const double te = std::max(t, setup_.loads[next_load_].time);
    rk4(t, te - t);
    t = te;
    while (next_load_ < setup_.loads.size() && setup_.loads[next_load_].time <= t + tol) {
      const LoadStep& l = setup_.loads[next_load_++];
      agents_[l.agent]->dP += l.dP;
      agents_[l.agent]->dQ += l.dQ;
    }
  }
  rk4(t, t_end - t);
  for (auto& a : agents_) a->from = a->set;
  ++steps_;
  time_ = t_end;
}

void PlantServer::publish() {
  const std::vector<SetPoints> u = effective_set_points();
  std::vector<Measurement> y(agents_.size());
  setup_.plant->measure(x_, u, y);
  for (std::size_t i = 0; i < agents_.size(); ++i) {
    Agent& a = *agents_[i];
    ss::DeviceImage image;
    image.measurement = y[i];
    image.step = step_;
    image.plant_time = time_;
    ss::encode_dynamic(image, a.settings, a.registers());
  }
}

void PlantServer::record() {
  const std::size_t n = agents_.size();
  const std::vector<SetPoints> u = effective_set_points();
  std::vector<Measurement> y(n);
  setup_.plant->measure(x_, u, y);
  log_.push_back(time_);
  for (std::size_t i = 0; i < n; ++i) log_.push_back(y[i].v);
  for (std::size_t i = 0; i < n; ++i) log_.push_back(y[i].q);
  for (std::size_t i = 0; i < n; ++i) log_.push_back(agents_[i]->set.vn);
  for (std::size_t i = 0; i < n; ++i) log_.push_back(y[i].soc);
  for (std::size_t i = 0; i < n; ++i) log_.push_back(y[i].p);
}

std::string PlantServer::log_csv() const {
  std::lock_guard lock(mu_);
  std::string out = "time";
  for (const char* q : {"V", "Q", "Vn", "E", "P"})
    for (const auto& id : setup_.ids) out += std::string(",") + q + "[" + id + "]";
  out += '\n';
  const std::size_t width = 1 + 5 * agents_.size();
  for (std::size_t r = 0; r + width <= log_.size(); r += width) {
    for (std::size_t c = 0; c < width; ++c) {
      if (c) out += ',';
      out += format_number(log_[r + c]);
    }
    out += '\n';
  }
  return out;
}

void PlantServer::run_plant() {
  const double h = options_.period;
  const auto wall0 = Clock::now();
  std::string failure;
  {
    std::unique_lock lock(mu_);
    // The last step is the first grid time at or past the duration.
    while (!stop_ && time_ < options_.duration - 1e-9 * h) {
      if (options_.lock_step) {
        const auto deadline = Clock::now() + seconds(options_.lock_step_timeout);
        cv_.wait_until(lock, deadline, [&] { return stop_ || all_acknowledged(); });
        if (stop_) break;
        if (!all_acknowledged()) {
          std::string missing;
          for (std::size_t i = 0; i < agents_.size(); ++i)
            if (agents_[i]->ack < step_)
              missing += (missing.empty() ? "" : ", ") + printable(setup_.ids[i]);
          failure = fmt::format("lock-step: step {} (t = {} s) not acknowledged within {} s by {}",
                                step_, format_number(time_), options_.lock_step_timeout, missing);
          break;
        }
      } else {
        const auto due = wall0 + seconds(static_cast<double>(steps_ + 1) * h);
        if (cv_.wait_until(lock, due, [&] { return stop_.load(); })) break;
        if (Clock::now() > due + seconds(h)) ++outcome_.late_periods;
      }
      advance(h);
      if (options_.lock_step) ++step_;
      publish();
      record();
    }
    outcome_.completed = time_ >= options_.duration - 1e-9 * h;
    outcome_.failure = failure;
    outcome_.end_time = time_;
    outcome_.steps = steps_;
  }
  finished_at_ = Clock::now();
  finished_ = true;
  thread_done();
}

void PlantServer::serve(std::size_t i) {
  Agent& a = *agents_[i];
  std::vector<std::uint8_t> query(MODBUS_TCP_MAX_ADU_LENGTH);
  while (!stop_) {
    if (finished_ &&
        (a.clients.empty() || Clock::now() > finished_at_.load() + seconds(options_.linger)))
      break;
    fd_set set;
    FD_ZERO(&set);
    FD_SET(a.listen_fd, &set);
    int max_fd = a.listen_fd;
    for (int fd : a.clients) {
      FD_SET(fd, &set);
      max_fd = std::max(max_fd, fd);
    }
    timeval tv{0, kSelectTickMicroseconds};
    const int ready = ::select(max_fd + 1, &set, nullptr, nullptr, &tv);
    if (ready < 0) {
      if (errno == EINTR) continue;
      break;
    }
    if (ready == 0) continue;
    if (FD_ISSET(a.listen_fd, &set)) {
      const int fd = ::accept4(a.listen_fd, nullptr, nullptr, SOCK_CLOEXEC);
      if (fd >= 0) {
        if (static_cast<int>(a.clients.size()) >= options_.max_connections || fd >= FD_SETSIZE)
          ::close(fd);
        else {
          a.clients.push_back(fd);
          connections_changed(i, +1);
        }
      }
    }
    for (auto it = a.clients.begin(); it != a.clients.end();) {
      if (!FD_ISSET(*it, &set)) {
        ++it;
        continue;
      }
      modbus_set_socket(a.ctx, *it);
      const int rc = modbus_receive(a.ctx, query.data());
      if (rc > 0) handle(i, a.ctx, query.data(), rc);
      if (rc == -1) {  // closed by the peer, or a request libmodbus could not frame
        ::close(*it);
        it = a.clients.erase(it);
        connections_changed(i, -1);
      } else {
        ++it;
      }
    }
  }
  for (int fd : a.clients) ::close(fd);
  a.clients.clear();
  modbus_set_socket(a.ctx, -1);
  thread_done();
}

void PlantServer::handle(std::size_t i, void* vctx, const std::uint8_t* q, int length) {
  auto* ctx = static_cast<modbus_t*>(vctx);
  const int h = modbus_get_header_length(ctx);
  std::lock_guard lock(mu_);
  ++outcome_.requests;
  Agent& a = *agents_[i];
  const auto exception = [&](int code) {
    ++outcome_.exceptions;
    modbus_reply_exception(ctx, q, static_cast<unsigned>(code));
  };
  if (length <= h) return exception(MODBUS_EXCEPTION_ILLEGAL_FUNCTION);
  const auto u16 = [&](int at) { return (q[at] << 8) | q[at + 1]; };
  const int fc = q[h];
  // Writes are checked here before libmodbus applies them: only whole writable points, with
  // values that decode (libmodbus itself knows no read-only registers).
  int address = -1, count = 0;
  const std::uint8_t* values = nullptr;
  if (fc == MODBUS_FC_WRITE_SINGLE_REGISTER) {
    if (length < h + 5) return exception(MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE);
    address = u16(h + 1);
    count = 1;
    values = q + h + 3;
  } else if (fc == MODBUS_FC_WRITE_MULTIPLE_REGISTERS) {
    if (length < h + 6) return exception(MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE);
    address = u16(h + 1);
    count = u16(h + 3);
    if (count < 1 || count > MODBUS_MAX_WRITE_REGISTERS || q[h + 5] != 2 * count ||
        length < h + 6 + 2 * count)
      return exception(MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE);
    values = q + h + 6;
  } else if (fc == MODBUS_FC_WRITE_AND_READ_REGISTERS) {
    if (length < h + 10) return exception(MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE);
    address = u16(h + 5);
    count = u16(h + 7);
    if (count < 1 || count > MODBUS_MAX_WR_WRITE_REGISTERS || q[h + 9] != 2 * count ||
        length < h + 10 + 2 * count)
      return exception(MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE);
    values = q + h + 10;
  } else if (fc == MODBUS_FC_MASK_WRITE_REGISTER) {
    return exception(MODBUS_EXCEPTION_ILLEGAL_FUNCTION);  // bit-level writes of set points: no
  }
  if (count > 0) {
    if (!writable(address, count)) return exception(MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS);
    std::vector<std::uint16_t> next(a.registers().begin(), a.registers().end());
    for (int k = 0; k < count; ++k)
      next[address - ss::kBaseAddress + k] =
          static_cast<std::uint16_t>((values[2 * k] << 8) | values[2 * k + 1]);
    ss::RawSetPoints raw{};
    const auto at = [&](std::uint16_t addr) { return &next[addr - ss::kBaseAddress]; };
    std::copy_n(at(ss::kControlsAddress + ss::controls::kWSet), 2, raw.wset);
    std::copy_n(at(ss::kControlsAddress + ss::controls::kVarSet), 2, raw.varset);
    std::copy_n(at(ss::kLockstepAddress + ss::lockstep::kVnSet), 2, raw.vnset);
    const auto sp = ss::decode_set_points(raw, a.scales);
    const std::uint64_t ack = ss::decode_uint64(
        std::span<const std::uint16_t>(next)
            .subspan(ss::kLockstepAddress + ss::lockstep::kStepAck - ss::kBaseAddress)
            .first<4>());
    // A set point "not implemented", or an acknowledgement of a step not yet published.
    if (!sp || ack > step_) return exception(MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE);
    if (modbus_reply(ctx, q, length, a.mapping) < 0) return;
    a.set = *sp;
    a.ack = ack;
    cv_.notify_all();
    return;
  }
  // Reads and everything else: libmodbus answers, with exceptions for unknown functions and
  // addresses outside the map (the map has no coils, discrete inputs or input registers).
  if (modbus_reply(ctx, q, length, a.mapping) < 0) return;
  if (fc == MODBUS_FC_READ_HOLDING_REGISTERS) {
    const int first = u16(h + 1), n = u16(h + 3);
    if (first < ss::kBaseAddress || first + n > ss::kBaseAddress + ss::kMapSize || n < 1 ||
        n > MODBUS_MAX_READ_REGISTERS)
      ++outcome_.exceptions;
  } else if (fc != MODBUS_FC_REPORT_SLAVE_ID) {
    ++outcome_.exceptions;  // no coils, discrete inputs or input registers; unknown functions
  }
}

ScenarioPlant::ScenarioPlant(const Scenario& scenario, const ss::MapSettings& map)
    : model_(scenario_model(scenario)) {
  if (scenario.plant == PlantModel::kNetwork)
    throw InputError(
        "perron plant serves the abstract plant only; the network plant ([plant] "
        "model = \"network\") is not available to it yet",
        scenario.file);
  map.validate();
  plant_ = std::make_unique<AbstractFleetPlant>(model_);
  const std::vector<double> x0 = initial_state(scenario, model_);
  const std::size_t n = static_cast<std::size_t>(model_.num_agents());
  const ConstStateView x(x0, n);
  setup_.plant = plant_.get();
  setup_.ids = model_.graph.ids();
  setup_.plant_state.assign(x.e().begin(), x.e().end());
  for (std::size_t i = 0; i < n; ++i) {
    setup_.set_points.push_back({x.vn()[i], x.q()[i], x.p()[i]});
    // dE/dt = -KP P / T in per unit  <=>  dE/dt = -P[W] / (WHRtg[Wh] * 3600 s/h).
    setup_.capacity_wh.push_back(map.power_base * model_.gains.time_scale /
                                 (model_.agents[i].inv_capacity * 3600.0));
  }
  for (const auto& e : scenario.events)
    if (e.event.kind == EventKind::kLoad)
      setup_.loads.push_back({e.event.time, e.event.agent, e.event.dP, e.event.dQ});
}

PlantSetup ScenarioPlant::setup() const { return setup_; }

}  // namespace perron::runtime
