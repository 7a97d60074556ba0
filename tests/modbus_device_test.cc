// The Modbus device client against the plant server on 127.0.0.1 (ephemeral ports): it finds
// the SunSpec models by walking the chain, reads the measurement the plant computed, writes its
// set points into the documented registers (checked with a raw libmodbus client, not through the
// client's own decoding), waits for lock-step steps with a bounded timeout, reconnects to a
// restarted device, and refuses a device that lacks a required model.
#include "perron/runtime/modbus_device.hpp"

#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <modbus/modbus.h>
#include <netinet/in.h>
#include <sys/select.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <memory>
#include <thread>

#include "perron/error.hpp"
#include "perron/runtime/plant_server.hpp"

namespace perron::runtime {
namespace {

namespace ss = sunspec;
using Clock = std::chrono::steady_clock;

// Two BESSs, a load step at B2 between two grid times of a 10 ms period.
constexpr const char* kTwoAgents = R"(
[scenario]
name = "two"
duration = 1.0
output_interval = 0.01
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

struct Fleet {
  Scenario scenario = parse_scenario(kTwoAgents, "two.toml");
  ScenarioPlant plant{scenario, ss::MapSettings{}};
};

PlantServerOptions options(bool lock_step, int port_base = 0) {
  PlantServerOptions o;
  o.port_base = port_base;
  o.lock_step = lock_step;
  o.duration = 1.0;
  o.lock_step_timeout = 5.0;
  return o;
}

ModbusDeviceOptions device_at(int port, double timeout = 2.0) {
  ModbusDeviceOptions o;
  o.port = port;
  o.timeout = timeout;
  return o;
}

// A raw libmodbus client for register-level checks.
struct RawClient {
  modbus_t* ctx;
  explicit RawClient(int port) : ctx(modbus_new_tcp("127.0.0.1", port)) {
    modbus_set_response_timeout(ctx, 1, 0);
    EXPECT_EQ(modbus_connect(ctx), 0) << modbus_strerror(errno);
  }
  ~RawClient() {
    modbus_close(ctx);
    modbus_free(ctx);
  }
  std::vector<std::uint16_t> read(int address, int count) {
    std::vector<std::uint16_t> v(count);
    EXPECT_EQ(modbus_read_registers(ctx, address, count, v.data()), count)
        << modbus_strerror(errno);
    return v;
  }
};

TEST(ModbusDevice, DiscoversTheChainAndReadsWhatThePlantMeasures) {
  Fleet f;
  PlantServer server(f.plant.setup(), options(true));
  server.start();
  ModbusDevice b2(device_at(server.ports()[1]));
  EXPECT_EQ(b2.layout().measurement, ss::kMeasurementAddress);
  EXPECT_EQ(b2.layout().lockstep, ss::kLockstepAddress);
  EXPECT_TRUE(b2.lock_step());
  EXPECT_EQ(b2.scales().power_base, 10000.0);
  const DeviceReading r = b2.read();
  EXPECT_EQ(r.step, 1u);
  EXPECT_EQ(r.plant_time, 0.0);
  // initial_state: Vn = v0 + KQ q0, so V(0) = v0 = 1; Q = q0, P = p0, E = soc0.
  EXPECT_NEAR(r.measurement.v, 1.0, 0.5e-2 / 230.0);
  EXPECT_NEAR(r.measurement.q, 0.1, 0.5 / 10000.0);
  EXPECT_NEAR(r.measurement.p, 0.05, 0.5 / 10000.0);
  EXPECT_NEAR(r.measurement.soc, 0.6, 0.5e-4);
  const auto sp = b2.read_set_points();
  ASSERT_TRUE(sp.has_value());
  EXPECT_NEAR(sp->vn, 1.0 + 0.25 * 0.1, 1e-6);
  EXPECT_NEAR(sp->q, 0.1, 1e-6);
  EXPECT_NEAR(sp->p, 0.05, 1e-6);
  server.request_stop();
  EXPECT_TRUE(server.wait_for(2.0));
}

TEST(ModbusDevice, WritesTheDocumentedRegisters) {
  Fleet f;
  PlantServer server(f.plant.setup(), options(true));
  server.start();
  ModbusDevice b1(device_at(server.ports()[0]));
  (void)b1.read();
  b1.write({1.0321, -0.0456, 0.1234}, 1);
  RawClient raw(server.ports()[0]);
  // 704 WSet at 40225 + 24, VarSet at 40225 + 40 (int32, sf -2, W and var); the vendor model's
  // VnSet at 40360 + 2 (int32, sf -4, V) and StepAck at 40360 + 4 (uint64).
  const auto wset = raw.read(40249, 2);
  const auto varset = raw.read(40265, 2);
  const auto vendor = raw.read(40362, 6);
  const auto i32 = [](const std::vector<std::uint16_t>& v, int k) {
    return static_cast<std::int32_t>((static_cast<std::uint32_t>(v[k]) << 16) | v[k + 1]);
  };
  EXPECT_EQ(i32(wset, 0), 123400);     // 0.1234 pu * 10 kVA = 1234.00 W
  EXPECT_EQ(i32(varset, 0), -45600);   // -456.00 var
  EXPECT_EQ(i32(vendor, 0), 2373830);  // 1.0321 * 230 V = 237.3830 V
  EXPECT_EQ(vendor[2], 0);
  EXPECT_EQ(vendor[5], 1);  // StepAck = 1
  const auto back = b1.read_set_points();
  EXPECT_NEAR(back->p, 0.1234, 1e-12);
  EXPECT_THROW(b1.write({NAN, 0.0, 0.0}, 1), RunFailure);
}

TEST(ModbusDevice, LockStepReadWaitsBoundedThenFails) {
  Fleet f;
  PlantServer server(f.plant.setup(), options(true));
  server.start();
  ModbusDevice b1(device_at(server.ports()[0], 0.3));
  const auto r = b1.read();
  b1.write(*b1.read_set_points(), r.step);
  // B2 never acknowledges: the plant stays at step 1 and B1's next read times out.
  const auto t0 = Clock::now();
  EXPECT_THROW(b1.read(), RunFailure);
  const double waited = std::chrono::duration<double>(Clock::now() - t0).count();
  EXPECT_GE(waited, 0.3);
  EXPECT_LT(waited, 2.0);
  EXPECT_GT(b1.counters().step_polls, 0u);
  EXPECT_EQ(server.step(), 1u);
}

TEST(ModbusDevice, ReconnectsToARestartedDevice) {
  Fleet f;
  auto first = std::make_unique<PlantServer>(f.plant.setup(), options(false));
  first->start();
  const int port_b1 = first->ports()[0];
  ModbusDevice b1(device_at(port_b1, 3.0));
  (void)b1.read();
  first.reset();  // the device goes away: connection reset
  // The same device comes back on the same port (B1 is agent 0: port_base + 0).
  PlantServer second(f.plant.setup(), options(false, port_b1));
  try {
    second.start();
  } catch (const RunFailure& e) {
    GTEST_SKIP() << "port " << port_b1 << " taken meanwhile: " << e.what();
  }
  const auto r = b1.read();
  EXPECT_EQ(b1.counters().reconnects, 1u);
  EXPECT_NEAR(r.measurement.v, 1.0, 1e-3);
}

TEST(ModbusDevice, NoDeviceIsARunFailureWithinTheTimeout) {
  // A port nobody listens on (bind an ephemeral one, learn it, close it).
  Fleet f;
  int port = 0;
  {
    PlantServer s(f.plant.setup(), options(false));
    s.start();
    port = s.ports()[0];
  }
  const auto t0 = Clock::now();
  EXPECT_THROW(ModbusDevice(device_at(port, 0.2)), RunFailure);
  EXPECT_LT(std::chrono::duration<double>(Clock::now() - t0).count(), 2.0);
}

// A minimal SunSpec server of the test's own (libmodbus, one client) serving a given map.
class StaticServer {
 public:
  explicit StaticServer(const std::vector<std::uint16_t>& map) {
    ctx_ = modbus_new_tcp("127.0.0.1", 0);
    listen_ = modbus_tcp_listen(ctx_, 1);
    sockaddr_in addr{};
    socklen_t len = sizeof addr;
    getsockname(listen_, reinterpret_cast<sockaddr*>(&addr), &len);
    port_ = ntohs(addr.sin_port);
    mapping_ = modbus_mapping_new_start_address(0, 0, 0, 0, ss::kBaseAddress, map.size(), 0, 0);
    std::copy(map.begin(), map.end(), mapping_->tab_registers);
    thread_ = std::thread([this] { run(); });
  }
  ~StaticServer() {
    stop_ = true;
    thread_.join();
    close(listen_);
    modbus_mapping_free(mapping_);
    modbus_free(ctx_);
  }
  int port() const { return port_; }

 private:
  void run() {
    int client = -1;
    std::uint8_t q[MODBUS_TCP_MAX_ADU_LENGTH];
    while (!stop_) {
      fd_set set;
      FD_ZERO(&set);
      const int fd = client >= 0 ? client : listen_;
      FD_SET(fd, &set);
      timeval tv{0, 20000};
      if (select(fd + 1, &set, nullptr, nullptr, &tv) <= 0) continue;
      if (client < 0) {
        client = accept(listen_, nullptr, nullptr);
        continue;
      }
      modbus_set_socket(ctx_, client);
      const int rc = modbus_receive(ctx_, q);
      if (rc > 0) modbus_reply(ctx_, q, rc, mapping_);
      if (rc < 0) {
        close(client);
        client = -1;
      }
    }
    if (client >= 0) close(client);
  }
  modbus_t* ctx_;
  modbus_mapping_t* mapping_;
  int listen_, port_;
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

TEST(ModbusDevice, MissingModelIsAClearRunFailure) {
  auto map = ss::encode_map(ss::DeviceImage{}, ss::MapSettings{});
  map[ss::kBatteryAddress - ss::kBaseAddress] = 803;  // a lithium-ion bank model, not 802
  StaticServer device(map);
  try {
    ModbusDevice d(device_at(device.port(), 1.0));
    FAIL() << "accepted a device without model 802";
  } catch (const RunFailure& e) {
    EXPECT_NE(std::string(e.what()).find("model 802 (battery) missing"), std::string::npos)
        << e.what();
  }
}

TEST(ModbusDeviceOptions, ValidateNamesTheConstraint) {
  ModbusDeviceOptions o;
  o.port = 0;
  EXPECT_THROW(o.validate(), InputError);
  o = {};
  o.timeout = -1;
  EXPECT_THROW(o.validate(), InputError);
  o = {};
  o.host.clear();
  EXPECT_THROW(o.validate(), InputError);
}

}  // namespace
}  // namespace perron::runtime
