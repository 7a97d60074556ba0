// The plant server: in lock-step it advances exactly when every agent has acknowledged the
// step (not before, once after); what it integrates equals the ODE solved by hand (for the
// abstract plant at held set points E(t) is linear in t: E(t) = E0 - KP (P t + dP (t - te)^+) / T,
// a load step dP at te); malformed Modbus requests are answered with exceptions and never stop
// the server; every server stops by itself at its duration, on request and on a stalled
// lock-step, within bounded time; fleet files give the [runtime] keys with their lines.
#include "perron/runtime/plant_server.hpp"

#include <gtest/gtest.h>
#include <modbus/modbus.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <random>
#include <sstream>
#include <thread>

#include "perron/atomic_file.hpp"
#include "perron/closed_loop.hpp"
#include "perron/error.hpp"
#include "perron/runtime/fleet.hpp"
#include "perron/runtime/modbus_device.hpp"
#include "test_paths.hpp"

namespace perron::runtime {
namespace {

namespace ss = sunspec;
using Clock = std::chrono::steady_clock;

constexpr const char* kTwoAgents = R"(
[scenario]
name = "two"
duration = 1.0
output_interval = 0.01
[control]
time_scale = 2.0
[[agent]]
id = "B1"
kappa = 1.0
droop_q = 0.5
inv_capacity = 0.5
soc0 = 0.8
p0 = 0.1
q0 = 0.2
leader = true
[[agent]]
id = "B2"
kappa = 1.05
droop_q = 0.25
inv_capacity = 0.25
soc0 = 0.6
p0 = 0.05
q0 = 0.1
[[link]]
from = "B1"
to = "B2"
[[link]]
from = "B2"
to = "B1"
[[event]]
time = 0.035
kind = "load"
agent = "B2"
dP = 0.02
dQ = 0.03
)";

PlantServerOptions lock_step_options(double duration = 1.0) {
  PlantServerOptions o;
  o.port_base = 0;
  o.lock_step = true;
  o.duration = duration;
  o.period = 0.01;
  o.lock_step_timeout = 5.0;
  return o;
}

ModbusDeviceOptions device_at(int port) {
  ModbusDeviceOptions o;
  o.port = port;
  o.timeout = 2.0;
  return o;
}

// Waits (bounded) until `pred` holds.
template <class Pred>
bool eventually(Pred pred, double seconds = 2.0) {
  const auto end = Clock::now() + std::chrono::milliseconds(static_cast<int>(seconds * 1000));
  while (Clock::now() < end) {
    if (pred()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  return pred();
}

// The rows of the plant's log as numbers.
std::vector<std::vector<double>> rows_of(const std::string& csv) {
  std::vector<std::vector<double>> rows;
  std::istringstream in(csv);
  std::string line;
  std::getline(in, line);  // header
  while (std::getline(in, line)) {
    std::vector<double> row;
    std::istringstream cells(line);
    std::string cell;
    while (std::getline(cells, cell, ',')) row.push_back(std::stod(cell));
    rows.push_back(row);
  }
  return rows;
}

TEST(PlantServerLockStep, AdvancesExactlyAfterEveryAcknowledgement) {
  const Scenario sc = parse_scenario(kTwoAgents, "two.toml");
  ScenarioPlant fleet(sc, ss::MapSettings{});
  PlantServer server(fleet.setup(), lock_step_options());
  server.start();
  ModbusDevice b1(device_at(server.ports()[0])), b2(device_at(server.ports()[1]));
  for (std::uint64_t k = 1; k <= 5; ++k) {
    const auto r1 = b1.read();
    const auto r2 = b2.read();
    ASSERT_EQ(r1.step, k);
    ASSERT_EQ(r2.step, k);
    EXPECT_DOUBLE_EQ(r1.plant_time, 0.01 * static_cast<double>(k - 1));
    b1.write(*b1.read_set_points(), k);
    // One of two acknowledgements: the plant must not move.
    std::this_thread::sleep_for(std::chrono::milliseconds(30));
    EXPECT_EQ(server.step(), k);
    b2.write(*b2.read_set_points(), k);
    EXPECT_TRUE(eventually([&] { return server.step() == k + 1; }));
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
    EXPECT_EQ(server.step(), k + 1);  // once, not twice
  }
  server.request_stop();
  EXPECT_TRUE(server.wait_for(2.0));
}

// An agent whose process dies (its connection closes) is not waited for; when it comes back
// it is waited for again, and it continues from the set points its device held.
TEST(PlantServerLockStep, AgentThatLeftIsNotWaitedForUntilItReturns) {
  const Scenario sc = parse_scenario(kTwoAgents, "two.toml");
  ScenarioPlant fleet(sc, ss::MapSettings{});
  PlantServer server(fleet.setup(), lock_step_options());
  server.start();
  ModbusDevice b1(device_at(server.ports()[0]));
  auto b2 = std::make_unique<ModbusDevice>(device_at(server.ports()[1]));
  for (auto* d : {&b1, b2.get()}) d->write(*d->read_set_points(), d->read().step);
  ASSERT_TRUE(eventually([&] { return server.step() == 2; }));
  b2->write({1.01, 0.11, 0.06}, 2);  // B2's last command, then it dies before reading step 3
  b2.reset();
  b1.write(*b1.read_set_points(), b1.read().step);
  EXPECT_TRUE(eventually([&] { return server.step() == 3; }));  // without B2
  b1.write(*b1.read_set_points(), b1.read().step);
  EXPECT_TRUE(eventually([&] { return server.step() == 4; }));
  b2 = std::make_unique<ModbusDevice>(device_at(server.ports()[1]));  // B2 restarts
  const auto held = b2->read_set_points();
  EXPECT_NEAR(held->p, 0.06, 1e-9);
  EXPECT_EQ(b2->read().step, 4u);
  b1.write(*b1.read_set_points(), b1.read().step);
  std::this_thread::sleep_for(std::chrono::milliseconds(30));
  EXPECT_EQ(server.step(), 4u);  // waits for the returned B2 again
  b2->write(*held, 4);
  EXPECT_TRUE(eventually([&] { return server.step() == 5; }));
}

// The ODE oracle: agents hold their initial set points, so for the abstract plant
//   E_i(t) = E_i(0) - KP_i (P_i t + dP_i (t - te)^+) / T,   V = Vn - KQ (Q + dQ (t >= te)).
TEST(PlantServerLockStep, IntegratesTheAbstractPlantExactly) {
  const Scenario sc = parse_scenario(kTwoAgents, "two.toml");
  ScenarioPlant fleet(sc, ss::MapSettings{});
  const double h = 0.01, T = 2.0, te = 0.035;
  PlantServer server(fleet.setup(), lock_step_options(0.1));
  server.start();
  {
    ModbusDevice b1(device_at(server.ports()[0])), b2(device_at(server.ports()[1]));
    const auto held1 = *b1.read_set_points();
    const auto held2 = *b2.read_set_points();
    for (std::uint64_t k = 1; k <= 10; ++k) {
      const auto r2 = b2.read();
      (void)b1.read();
      const double t = r2.plant_time;
      const double e2 = 0.6 - 0.25 * (0.05 * t + 0.02 * std::max(0.0, t - te)) / T;
      EXPECT_NEAR(r2.measurement.soc, e2, 0.5e-4 + 1e-12) << "t = " << t;
      const double q2 = 0.1 + (t >= te ? 0.03 : 0.0);
      EXPECT_NEAR(r2.measurement.q, q2, 0.5e-4 + 1e-12) << "t = " << t;
      EXPECT_NEAR(r2.measurement.v, held2.vn - 0.25 * q2, 0.5e-2 / 230 + 1e-6) << "t = " << t;
      b1.write(held1, k);
      b2.write(held2, k);
    }
  }  // the agents disconnect: the servers need not linger
  // The plant's own log is the exact (unquantised) trajectory: E to rounding.
  EXPECT_TRUE(server.wait_for(3.0));
  const PlantOutcome out = server.wait();
  EXPECT_TRUE(out.completed) << out.failure;
  EXPECT_EQ(out.steps, 10u);
  const auto rows = rows_of(server.log_csv());
  ASSERT_EQ(rows.size(), 11u);  // t = 0, h, .., 10 h
  for (std::size_t k = 0; k < rows.size(); ++k) {
    const double t = rows[k][0];
    EXPECT_NEAR(t, h * static_cast<double>(k), 1e-15);
    // Columns: time, V[B1], V[B2], Q[..], Vn[..], E[B1], E[B2], P[..].
    const double e1 = 0.8 - 0.5 * 0.1 * t / T;
    const double e2 = 0.6 - 0.25 * (0.05 * t + 0.02 * std::max(0.0, t - te)) / T;
    EXPECT_NEAR(rows[k][7], e1, 1e-14);
    EXPECT_NEAR(rows[k][8], e2, 1e-14);
    EXPECT_NEAR(rows[k][10], 0.05 + (t >= te ? 0.02 : 0.0), 1e-6);  // P[B2] as delivered
  }
}

// Changing set points: B1 commands P_k = 0.1 + 0.01 k at step k. With the ramp the battery
// integrates the trapezoid of the commands, E(t_K) = E0 - (KP / T) h sum_k (P_{k-1} + P_k) / 2;
// with a step it integrates the commands themselves, E0 - (KP / T) h sum_k P_k.
TEST(PlantServerLockStep, RampOrStepOfTheSetPointsIsIntegratedExactly) {
  const Scenario sc = parse_scenario(kTwoAgents, "two.toml");
  ScenarioPlant fleet(sc, ss::MapSettings{});
  const double h = 0.01, T = 2.0, KP = 0.5;
  for (const bool ramp : {true, false}) {
    PlantServerOptions o = lock_step_options(0.1);
    o.ramp = ramp;
    PlantServer server(fleet.setup(), o);
    server.start();
    {
      ModbusDevice b1(device_at(server.ports()[0])), b2(device_at(server.ports()[1]));
      const auto held2 = *b2.read_set_points();
      SetPoints sp1 = *b1.read_set_points();
      for (std::uint64_t k = 1; k <= 10; ++k) {
        (void)b1.read();
        (void)b2.read();
        sp1.p = 0.1 + 0.01 * static_cast<double>(k);
        b1.write(sp1, k);
        b2.write(held2, k);
      }
    }
    ASSERT_TRUE(server.wait_for(3.0));
    const auto rows = rows_of(server.log_csv());
    ASSERT_EQ(rows.size(), 11u);
    double e1 = 0.8;
    for (std::size_t k = 1; k < rows.size(); ++k) {
      const double prev = 0.1 + 0.01 * static_cast<double>(k - 1);
      const double next = 0.1 + 0.01 * static_cast<double>(k);
      e1 -= KP / T * h * (ramp ? 0.5 * (prev + next) : next);
      EXPECT_NEAR(rows[k][7], e1, 1e-14) << (ramp ? "ramp" : "step") << ", k = " << k;
      EXPECT_NEAR(rows[k][9], next, 1e-12);  // P[B1] delivered at t_k: the command reached
    }
  }
}

// The paper's law run over Modbus in lock-step against the same sampled system with the plant
// integrated in-process in doubles (the oracle: E_{k+1} = E_k - (KP / T) h (P_k + P_{k+1}) / 2,
// Q, P, Vn = the commands). Every agent reads its device, the rates come from the law on the
// fleet state rebuilt from the readings (Vn = V + KQ Q, the droop inverted), the set points move
// by h r. The two runs differ only by the registers' resolution (1e-4 pu in W, var and SoC).
TEST(PlantServerLockStep, ClosedLoopOverModbusMatchesTheDirectlyIntegratedPlant) {
  const Scenario sc = parse_scenario(paper_case_toml(), "paper_case.toml");
  const ClosedLoopModel model = scenario_model(sc);
  ScenarioPlant fleet(sc, ss::MapSettings{});
  const std::size_t n = 4;
  const double h = 0.01;
  const int steps = 150;  // 1.5 s; the whole 80 s run (8000 steps) agrees to 1.3e-4 too
  PlantServer server(fleet.setup(), lock_step_options(h * steps));
  server.start();
  std::vector<std::unique_ptr<ModbusDevice>> devices;
  for (std::size_t i = 0; i < n; ++i)
    devices.push_back(std::make_unique<ModbusDevice>(device_at(server.ports()[i])));
  const std::vector<double> refs = model_references(model);
  std::vector<double> x(4 * n), dx(4 * n), work(rhs_workspace_size(model));
  // The oracle's state, from the same initial condition.
  std::vector<double> xo = initial_state(sc, model), dxo(4 * n);
  std::vector<SetPoints> sp(n);
  for (std::size_t i = 0; i < n; ++i) sp[i] = *devices[i]->read_set_points();
  double worst = 0.0;
  for (int k = 1; k <= steps; ++k) {
    const StateView v(x, n);
    std::vector<std::uint64_t> step(n);
    for (std::size_t i = 0; i < n; ++i) {
      const DeviceReading r = devices[i]->read();
      step[i] = r.step;
      const double kq = model.agents[i].droop_q;
      v.set_agent(i, {AbstractPlant::voltage_setpoint(kq, r.measurement.v, r.measurement.q),
                      r.measurement.q, r.measurement.soc, r.measurement.p});
    }
    for (std::size_t i = 0; i < 4 * n; ++i) worst = std::max(worst, std::abs(x[i] - xo[i]));
    closed_loop_rhs(model, refs, x, dx, work);
    closed_loop_rhs(model, refs, xo, dxo, work);
    const ConstStateView d(dx, n);
    const StateView o(xo, n);
    const ConstStateView dd(dxo, n);
    for (std::size_t i = 0; i < n; ++i) {
      sp[i] = {sp[i].vn + h * d.vn()[i], sp[i].q + h * d.q()[i], sp[i].p + h * d.p()[i]};
      devices[i]->write(sp[i], step[i]);
      const double p_next = o.p()[i] + h * dd.p()[i];
      o.e()[i] -=
          model.agents[i].inv_capacity / model.gains.time_scale * h * 0.5 * (o.p()[i] + p_next);
      o.vn()[i] += h * dd.vn()[i];
      o.q()[i] += h * dd.q()[i];
      o.p()[i] = p_next;
    }
    // The scenario's load steps in (t_{k-1}, t_k], picked up at the end of the period as the
    // plant does for a step on the grid.
    for (const auto& e : sc.events)
      if (e.event.kind == EventKind::kLoad && e.event.time > h * (k - 1) + 1e-12 &&
          e.event.time <= h * k + 1e-12)
        apply_load_event(model, e.event, xo);
  }
  devices.clear();
  ASSERT_TRUE(server.wait_for(3.0));
  EXPECT_TRUE(server.wait().completed);
  // Quantisation (<= 0.5e-4 per reading) feeds back through the law for 150 steps; the states
  // themselves move by O(0.1) over the run, so agreement to 5e-4 is not a coincidence
  // (measured: 1.2e-4).
  EXPECT_LT(worst, 5e-4);
  RecordProperty("max_state_difference", format_number(worst));
  const auto rows = rows_of(server.log_csv());
  const std::vector<double> x0 = initial_state(sc, model);  // the view must not outlive it
  const ConstStateView first(x0, n);
  EXPECT_GT(std::abs(rows.back()[13] - first.e()[0]), 1e-3);  // E[B1] did move
}

TEST(PlantServer, StopsByItselfAtItsDurationInRealTime) {
  const Scenario sc = parse_scenario(kTwoAgents, "two.toml");
  ScenarioPlant fleet(sc, ss::MapSettings{});
  PlantServerOptions o = lock_step_options(0.2);
  o.lock_step = false;
  PlantServer server(fleet.setup(), o);
  const auto t0 = Clock::now();
  server.start();
  ASSERT_TRUE(server.wait_for(5.0));
  const double wall = std::chrono::duration<double>(Clock::now() - t0).count();
  const PlantOutcome out = server.wait();
  EXPECT_TRUE(out.completed);
  EXPECT_EQ(out.steps, 20u);
  EXPECT_NEAR(out.end_time, 0.2, 1e-12);
  EXPECT_GE(wall, 0.2);  // real time: not faster than the wall clock
}

TEST(PlantServer, StopsOnRequestAndOnAStalledLockStep) {
  const Scenario sc = parse_scenario(kTwoAgents, "two.toml");
  ScenarioPlant fleet(sc, ss::MapSettings{});
  {
    PlantServer server(fleet.setup(), lock_step_options());
    server.start();
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    const auto t0 = Clock::now();
    server.request_stop();
    EXPECT_TRUE(server.wait_for(1.0));
    EXPECT_LT(std::chrono::duration<double>(Clock::now() - t0).count(), 1.0);
    EXPECT_FALSE(server.wait().completed);
  }
  PlantServerOptions o = lock_step_options();
  o.lock_step_timeout = 0.2;
  o.linger = 0.1;
  PlantServer server(fleet.setup(), o);
  server.start();
  ModbusDevice b1(device_at(server.ports()[0]));
  b1.write(*b1.read_set_points(), b1.read().step);
  ASSERT_TRUE(server.wait_for(3.0));
  const PlantOutcome out = server.wait();
  EXPECT_FALSE(out.completed);
  EXPECT_NE(out.failure.find("not acknowledged within 0.2 s by B2"), std::string::npos)
      << out.failure;
}

TEST(PlantServer, AnswersMalformedRequestsWithExceptions) {
  const Scenario sc = parse_scenario(kTwoAgents, "two.toml");
  ScenarioPlant fleet(sc, ss::MapSettings{});
  PlantServer server(fleet.setup(), lock_step_options());
  server.start();
  const int port = server.ports()[0];
  modbus_t* ctx = modbus_new_tcp("127.0.0.1", port);
  modbus_set_response_timeout(ctx, 1, 0);
  ASSERT_EQ(modbus_connect(ctx), 0);
  std::uint16_t regs[4];
  std::uint8_t bits[4];
  const auto expect_exception = [&](int rc, int err, const char* what) {
    EXPECT_EQ(rc, -1) << what;
    EXPECT_EQ(errno, err) << what << ": " << modbus_strerror(errno);
  };
  expect_exception(modbus_read_registers(ctx, 0, 2, regs), EMBXILADD, "read below the map");
  expect_exception(modbus_read_registers(ctx, ss::kBaseAddress + ss::kMapSize - 1, 2, regs),
                   EMBXILADD, "read past the map");
  expect_exception(modbus_read_input_registers(ctx, ss::kBaseAddress, 2, regs), EMBXILADD,
                   "input registers");
  expect_exception(modbus_read_bits(ctx, 0, 4, bits), EMBXILADD, "coils");
  expect_exception(modbus_write_register(ctx, ss::kMeasurementAddress, 1), EMBXILADD,
                   "write a read-only register (701 ID)");
  expect_exception(modbus_write_register(ctx, ss::kControlsAddress + ss::controls::kWSet, 1),
                   EMBXILADD, "write half of WSet");
  std::uint16_t ni[2] = {0x8000, 0x0000};
  expect_exception(modbus_write_registers(ctx, ss::kLockstepAddress + ss::lockstep::kVnSet, 2, ni),
                   EMBXILVAL, "VnSet 'not implemented'");
  std::uint16_t future[6] = {0x0023, 0x1860, 0, 0, 0, 2};  // VnSet 230 V, StepAck 2 > Step 1
  expect_exception(
      modbus_write_registers(ctx, ss::kLockstepAddress + ss::lockstep::kVnSet, 6, future),
      EMBXILVAL, "StepAck of a step not yet published");
  expect_exception(
      modbus_mask_write_register(ctx, ss::kControlsAddress + ss::controls::kWSet, 0xFFFF, 0),
      EMBXILFUN, "mask write");
  // An unknown function code, sent raw: libmodbus answers ILLEGAL_FUNCTION.
  const std::uint8_t raw[] = {0xFF, 0x41, 0x00, 0x00};
  ASSERT_GT(modbus_send_raw_request(ctx, raw, sizeof raw), 0);
  std::uint8_t rsp[MODBUS_TCP_MAX_ADU_LENGTH];
  // A raw confirmation comes back as bytes: MBAP (7), function | 0x80, exception code.
  ASSERT_EQ(modbus_receive_confirmation(ctx, rsp), 9);
  EXPECT_EQ(rsp[7], 0x41 | 0x80);
  EXPECT_EQ(rsp[8], MODBUS_EXCEPTION_ILLEGAL_FUNCTION);
  // The connection still serves good requests.
  EXPECT_EQ(modbus_read_registers(ctx, ss::kBaseAddress, 2, regs), 2);
  EXPECT_EQ(regs[0], ss::kMarkerHigh);
  modbus_close(ctx);
  modbus_free(ctx);

  // Garbage on a raw socket (a wrong protocol id, then a truncated frame): the server drops
  // that client and keeps serving others.
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<std::uint16_t>(port));
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ASSERT_EQ(::connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr), 0);
  const std::uint8_t junk[] = {0x00, 0x01, 0xBE, 0xEF, 0x00, 0xFF, 0x01, 0x10, 0x9C, 0x40};
  ASSERT_EQ(::send(fd, junk, sizeof junk, MSG_NOSIGNAL), static_cast<ssize_t>(sizeof junk));
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  ::close(fd);
  ModbusDevice b1(device_at(port));
  EXPECT_EQ(b1.read().step, 1u);
  server.request_stop();
  ASSERT_TRUE(server.wait_for(2.0));
  const PlantOutcome out = server.wait();
  EXPECT_GE(out.exceptions, 10u);
}

#ifdef PERRON_CLI
// `perron plant` as a process: it prints its ports, serves lock-step devices, and stops on
// SIGTERM within bounded time, writing its log; with a short --duration it stops by itself.
class PlantCli : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = std::filesystem::temp_directory_path() /
           ("perron-plantcli-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::create_directories(dir_);
  }
  void TearDown() override {
    if (pid_ > 0) {  // never leave a process behind
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, nullptr, 0);
    }
    std::filesystem::remove_all(dir_);
  }
  // Starts the CLI with stdout to a pipe; returns its first line (the "listening" JSON).
  std::string start(const std::vector<std::string>& args) {
    int fds[2];
    EXPECT_EQ(::pipe(fds), 0);
    pid_ = ::fork();
    if (pid_ == 0) {
      ::dup2(fds[1], 1);
      ::close(fds[0]);
      std::vector<char*> argv{const_cast<char*>(PERRON_CLI)};
      for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
      argv.push_back(nullptr);
      ::execv(PERRON_CLI, argv.data());
      ::_exit(127);
    }
    ::close(fds[1]);
    out_ = ::fdopen(fds[0], "r");
    return next_line();
  }
  std::string next_line() {
    char buf[4096];
    return std::fgets(buf, sizeof buf, out_) ? std::string(buf) : std::string();
  }
  // Waits (bounded) for the process to end; its exit code, or -1 if it had to be killed.
  int finish(double seconds) {
    const auto end = Clock::now() + std::chrono::milliseconds(static_cast<int>(seconds * 1000));
    int status = 0;
    while (Clock::now() < end) {
      if (::waitpid(pid_, &status, WNOHANG) == pid_) {
        pid_ = -1;
        return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    return -1;
  }
  // A base port whose next `count` ports were free a moment ago.
  static int free_port_base(int count) {
    for (int attempt = 0; attempt < 20; ++attempt) {
      const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
      sockaddr_in addr{};
      addr.sin_family = AF_INET;
      addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
      socklen_t len = sizeof addr;
      ::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr);
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len);
      ::close(fd);
      const int base = ntohs(addr.sin_port);
      if (base + count > 65535) continue;
      bool free = true;
      for (int k = 0; k < count && free; ++k) {
        const int probe = ::socket(AF_INET, SOCK_STREAM, 0);
        sockaddr_in a{};
        a.sin_family = AF_INET;
        a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
        a.sin_port = htons(static_cast<std::uint16_t>(base + k));
        free = ::bind(probe, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0;
        ::close(probe);
      }
      if (free) return base;
    }
    return 0;
  }
  std::filesystem::path dir_;
  pid_t pid_ = -1;
  FILE* out_ = nullptr;
};

TEST_F(PlantCli, ServesLockStepAndStopsOnSigterm) {
  const int base = free_port_base(4);
  ASSERT_GT(base, 0);
  const std::string log = (dir_ / "plant.csv").string();
  const std::string first =
      start({"plant", std::string(PERRON_SOURCE_DIR) + "/examples/paper_case.toml", "--lock-step",
             "--duration", "30", "--port-base", std::to_string(base), "--log", log});
  ASSERT_NE(first.find("\"listening\":[" + std::to_string(base) + ","), std::string::npos) << first;
  {
    std::vector<std::unique_ptr<ModbusDevice>> d;
    for (int i = 0; i < 4; ++i) d.push_back(std::make_unique<ModbusDevice>(device_at(base + i)));
    for (std::uint64_t k = 1; k <= 3; ++k)
      for (auto& dev : d) {
        const auto r = dev->read();
        ASSERT_EQ(r.step, k);
        dev->write(*dev->read_set_points(), k);
      }
    EXPECT_EQ(d[0]->read().step, 4u);
  }
  ASSERT_EQ(::kill(pid_, SIGTERM), 0);
  EXPECT_EQ(finish(5.0), 0);
  const std::string last = next_line();
  EXPECT_NE(last.find("\"stopped_by_signal\":true"), std::string::npos) << last;
  EXPECT_NE(last.find("\"steps\":3"), std::string::npos) << last;
  const auto rows = rows_of(perron::read_file(log));
  ASSERT_EQ(rows.size(), 4u);  // t = 0, h, 2h, 3h
  EXPECT_EQ(rows.back()[0], 0.03);
  std::fclose(out_);
}

TEST_F(PlantCli, StopsByItselfAtItsDuration) {
  const int base = free_port_base(4);
  ASSERT_GT(base, 0);
  // Real time: the fleet reader's default is launch's (lock_step = true, where the plant would
  // wait for agents), so the fleet file says so.
  const std::filesystem::path fleet = dir_ / "fleet.toml";
  write_file_atomic(
      fleet, perron::read_file(std::string(PERRON_SOURCE_DIR) + "/examples/paper_case.toml") +
                 "\n[runtime]\nlock_step = false\n");
  start({"plant", fleet.string(), "--duration", "0.1", "--port-base", std::to_string(base), "--log",
         (dir_ / "p.csv").string()});
  EXPECT_EQ(finish(5.0), 0);
  EXPECT_NE(next_line().find("\"completed\":true"), std::string::npos);
  std::fclose(out_);
}
#endif

// Seeded random requests (any function code, address, count and payload, byte counts right or
// wrong): the server answers or drops the client, never dies, and no request changes a
// register outside the four writable points.
TEST(PlantServer, RandomRequestsNeverChangeReadOnlyRegisters) {
  const Scenario sc = parse_scenario(kTwoAgents, "two.toml");
  ScenarioPlant fleet(sc, ss::MapSettings{});
  PlantServerOptions o = lock_step_options();
  o.lock_step_timeout = 120.0;  // B2 never acknowledges: no steps, and no stall verdict here
  PlantServer server(fleet.setup(), o);
  server.start();
  const int port = server.ports()[0];
  const auto snapshot = [&] {
    modbus_t* c = modbus_new_tcp("127.0.0.1", port);
    EXPECT_EQ(modbus_connect(c), 0);
    std::vector<std::uint16_t> map(ss::kMapSize);
    for (int at = 0; at < ss::kMapSize; at += 100) {
      const int count = std::min(100, ss::kMapSize - at);
      EXPECT_EQ(modbus_read_registers(c, ss::kBaseAddress + at, count, map.data() + at), count);
    }
    modbus_close(c);
    modbus_free(c);
    return map;
  };
  const auto before = snapshot();
  std::mt19937 rng(20261215);
  const auto pick = [&](int lo, int hi) { return std::uniform_int_distribution<int>(lo, hi)(rng); };
  modbus_t* ctx = nullptr;
  int answered = 0, dropped = 0;
  for (int r = 0; r < 200; ++r) {
    if (!ctx) {
      ctx = modbus_new_tcp("127.0.0.1", port);
      modbus_set_response_timeout(ctx, 0, 50000);
      ASSERT_EQ(modbus_connect(ctx), 0)
          << modbus_strerror(errno) << " after " << r << " requests, " << dropped << " dropped";
    }
    const int codes[] = {1, 2, 3, 4, 5, 6, 15, 16, 22, 23, 7, 8, 17, 43, pick(0, 255)};
    const int fc = codes[pick(0, 14)];
    const int address = pick(0, 3) == 0 ? pick(0, 65535) : pick(39990, 40400);
    const int count = pick(0, 130);
    std::vector<std::uint8_t> req = {0x01,
                                     static_cast<std::uint8_t>(fc),
                                     static_cast<std::uint8_t>(address >> 8),
                                     static_cast<std::uint8_t>(address & 0xFF),
                                     static_cast<std::uint8_t>(count >> 8),
                                     static_cast<std::uint8_t>(count & 0xFF)};
    if (fc == 15 || fc == 16 || fc == 23) {
      if (fc == 23) {  // write address, count after the read address, count
        const int wa = pick(0, 1) ? pick(40240, 40370) : pick(0, 65535), wc = pick(0, 8);
        for (int b : {wa >> 8, wa & 0xFF, wc >> 8, wc & 0xFF})
          req.push_back(static_cast<std::uint8_t>(b));
        req.push_back(static_cast<std::uint8_t>(pick(0, 1) ? 2 * wc : pick(0, 255)));
        for (int k = 0; k < 2 * wc; ++k) req.push_back(static_cast<std::uint8_t>(pick(0, 255)));
      } else {
        const int bytes = pick(0, 1) ? 2 * std::min(count, 20) : pick(0, 40);
        req.push_back(static_cast<std::uint8_t>(pick(0, 1) ? 2 * count : bytes));
        for (int k = 0; k < bytes; ++k) req.push_back(static_cast<std::uint8_t>(pick(0, 255)));
      }
    } else if (fc == 22) {
      for (int k = 0; k < 2; ++k) req.push_back(static_cast<std::uint8_t>(pick(0, 255)));
    }
    std::uint8_t rsp[MODBUS_TCP_MAX_ADU_LENGTH];
    if (modbus_send_raw_request(ctx, req.data(), static_cast<int>(req.size())) > 0 &&
        modbus_receive_confirmation(ctx, rsp) > 0) {
      ++answered;
    } else {  // dropped by the server (or a frame it is still waiting for): start afresh
      ++dropped;
      modbus_close(ctx);
      modbus_free(ctx);
      ctx = nullptr;
    }
  }
  if (ctx) {
    modbus_close(ctx);
    modbus_free(ctx);
  }
  EXPECT_GT(answered, 100);  // most requests are framed: answered or refused
  const auto after = snapshot();
  const auto writable = [](int address) {
    const int c = ss::kControlsAddress, l = ss::kLockstepAddress;
    return (address >= c + ss::controls::kWSet && address < c + ss::controls::kWSet + 2) ||
           (address >= c + ss::controls::kVarSet && address < c + ss::controls::kVarSet + 2) ||
           (address >= l + ss::lockstep::kVnSet && address < l + ss::lockstep::kStepAck + 4);
  };
  for (int k = 0; k < ss::kMapSize; ++k)
    if (!writable(ss::kBaseAddress + k))
      EXPECT_EQ(after[k], before[k]) << "register " << ss::kBaseAddress + k;
  // The device still works, with decodable set points.
  ModbusDevice b1(device_at(port));
  EXPECT_TRUE(b1.read_set_points().has_value());
  EXPECT_EQ(server.step(), 1u);
  RecordProperty("answered", answered);
  RecordProperty("dropped", dropped);
}

TEST(PlantServerOptions, ValidateNamesTheConstraint) {
  PlantServerOptions o;
  o.period = 0.0;
  EXPECT_THROW(o.validate(), InputError);
  o = {};
  o.port_base = 70000;
  EXPECT_THROW(o.validate(), InputError);
  o = {};
  o.duration = NAN;
  EXPECT_THROW(o.validate(), InputError);
}

// `perron plant` reads its fleet file with launch's reader (runtime/fleet.hpp): the keys it uses
// (period, lock_step, duration, modbus_port_base) and every other [runtime] key checked.
TEST(PlantFleet, ReadsItsRuntimeKeysWithTheFleetReader) {
  const std::string text = std::string(kTwoAgents) +
                           "[runtime]\nperiod = 0.02\nlock_step = false\nmodbus_port_base = 16000\n"
                           "base_port = 47000\n";
  const Fleet f = parse_fleet(text, "fleet.toml");
  EXPECT_EQ(f.runtime.period, 0.02);
  EXPECT_FALSE(f.runtime.lock_step);
  EXPECT_EQ(f.runtime.modbus_port_base, 16000);
  EXPECT_FALSE(f.runtime.duration.has_value());
  EXPECT_EQ(f.duration(), f.scenario.duration);
  EXPECT_EQ(f.scenario.agents.size(), 2u);
  const int runtime_line =
      static_cast<int>(std::count(text.begin(), text.end(), '\n')) - 4;  // "[runtime]"
  // An unknown [runtime] key (one the plant does not use either) is an error at its line.
  try {
    parse_fleet(text + "peroid = 0.01\n", "fleet.toml");
    FAIL();
  } catch (const InputError& e) {
    EXPECT_EQ(e.line(), runtime_line + 5) << e.located();
    EXPECT_NE(std::string(e.what()).find("unknown key 'peroid'"), std::string::npos) << e.what();
  }
  try {
    parse_fleet(text + "modbus_port_base = 0\n", "fleet.toml");
    FAIL();
  } catch (const InputError& e) {
    EXPECT_GT(e.line(), 0) << e.located();
  }
  // A scenario error after the [runtime] table keeps its own line number.
  const std::string after =
      std::string(kTwoAgents) + "[runtime]\nperiod = 0.1\n[solver]\nrtl = 1\n";
  try {
    parse_fleet(after, "f.toml");
    FAIL();
  } catch (const InputError& e) {
    EXPECT_EQ(e.line(), static_cast<int>(std::count(after.begin(), after.end(), '\n')))
        << e.located();
  }
}

}  // namespace
}  // namespace perron::runtime
