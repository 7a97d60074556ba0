#include "perron/runtime/modbus_device.hpp"

#include <fmt/core.h>
#include <modbus/modbus.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <thread>

#include "perron/error.hpp"

namespace perron::runtime {

namespace {

// Modbus requests carry at most 125 registers (read) and 123 (write multiple).
constexpr std::uint16_t kMaxReadRegisters = 125;

// A failed libmodbus call: errno and libmodbus' message. Internal; the public face is RunFailure.
struct ModbusCallError {
  int err;
  std::string message;
};

// A Modbus exception response (the device refused the request) is final; every other failure
// (reset, refused, timeout, garbled response) is a connection problem worth a reconnect.
bool is_exception_response(int err) { return err >= EMBXILFUN && err <= EMBXGTAR; }

[[noreturn]] void throw_call_error() {
  const int err = errno;
  throw ModbusCallError{err, modbus_strerror(err)};
}

void set_timeout(modbus_t* ctx, double seconds, int (*setter)(modbus_t*, uint32_t, uint32_t)) {
  const double s = std::max(seconds, 1e-3);
  const auto sec = static_cast<uint32_t>(s);
  const auto usec = static_cast<uint32_t>(std::llround((s - sec) * 1e6));
  setter(ctx, sec, std::min<uint32_t>(usec, 999999));
}

}  // namespace

template <class Op>
auto ModbusDevice::with_retry(Clock::time_point deadline, const char* what, Op&& op) {
  std::string last_error = "not connected";
  for (;;) {
    try {
      if (!ctx_) {
        connect(deadline);
        if (ever_connected_) ++counters_.reconnects;
        ever_connected_ = true;
      }
      return op();
    } catch (const ModbusCallError& e) {
      if (is_exception_response(e.err))
        throw RunFailure(fmt::format("{}: {} refused: {}", where(), what, e.message));
      last_error = e.message;
      disconnect();
    }
    if (Clock::now() >= deadline)
      throw RunFailure(fmt::format("{}: {} failed within {} s: {}", where(), what, options_.timeout,
                                   last_error));
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
}

void ModbusDeviceOptions::validate() const {
  if (host.empty()) throw InputError("modbus device: host must not be empty");
  if (port < 1 || port > 65535)
    throw InputError(fmt::format("modbus device: port must be in [1, 65535], got {}", port));
  if (unit_id < 0 || unit_id > 255)
    throw InputError(fmt::format("modbus device: unit_id must be in [0, 255], got {}", unit_id));
  require_positive(timeout, "modbus device: timeout");
  require_positive(poll_interval, "modbus device: poll_interval");
  if (poll_interval > timeout)
    throw InputError("modbus device: poll_interval must not exceed timeout");
}

ModbusDevice::ModbusDevice(ModbusDeviceOptions options) : options_(std::move(options)) {
  options_.validate();
  const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                           std::chrono::duration<double>(options_.timeout));
  // A constructor that throws runs no destructor: free the context here (a discovery failure
  // after a successful connect would leak it otherwise).
  try {
    with_retry(deadline, "connect", [] { return 0; });
  } catch (...) {
    disconnect();
    throw;
  }
}

ModbusDevice::~ModbusDevice() { disconnect(); }

std::string ModbusDevice::where() const {
  return fmt::format("modbus device {}:{}", options_.host, options_.port);
}

void ModbusDevice::disconnect() {
  if (!ctx_) return;
  modbus_close(ctx_);
  modbus_free(ctx_);
  ctx_ = nullptr;
}

void ModbusDevice::connect(Clock::time_point deadline) {
  disconnect();
  // The protocol-independent constructor: host names and IPv6 addresses ("::1") as well.
  ctx_ = modbus_new_tcp_pi(options_.host.c_str(), std::to_string(options_.port).c_str());
  if (!ctx_)
    throw RunFailure(where() + ": cannot create a libmodbus context: " + modbus_strerror(errno));
  modbus_set_slave(ctx_, options_.unit_id);
  const double left = std::chrono::duration<double>(deadline - Clock::now()).count();
  set_timeout(ctx_, std::min(options_.timeout, std::max(left, 1e-3)), &modbus_set_response_timeout);
  if (modbus_connect(ctx_) == -1) {
    const int err = errno;
    disconnect();
    errno = err;
    throw_call_error();
  }
  discover();
}

std::vector<std::uint16_t> ModbusDevice::read_registers(std::uint16_t address,
                                                        std::uint16_t count) {
  std::vector<std::uint16_t> out(count);
  for (std::uint16_t done = 0; done < count;) {
    const auto n = static_cast<std::uint16_t>(std::min<int>(kMaxReadRegisters, count - done));
    const int rc = modbus_read_registers(ctx_, address + done, n, out.data() + done);
    if (rc != n) {
      if (rc >= 0) errno = EMBBADDATA;
      throw_call_error();
    }
    done = static_cast<std::uint16_t>(done + n);
  }
  return out;
}

void ModbusDevice::write_registers(std::uint16_t address, std::span<const std::uint16_t> values) {
  const int n = static_cast<int>(values.size());
  if (modbus_write_registers(ctx_, address, n, values.data()) != n) throw_call_error();
}

void ModbusDevice::discover() {
  layout_ = sunspec::discover([this](std::uint16_t address, std::uint16_t count) {
    return read_registers(address, count);
  });
  const auto block = [this](std::uint16_t address, std::uint16_t length) {
    return read_registers(address, static_cast<std::uint16_t>(length + 2));
  };
  scales_ = sunspec::decode_scales(block(layout_.measurement, sunspec::measurement::kLength),
                                   block(layout_.controls, sunspec::controls::kLength),
                                   block(layout_.battery, sunspec::battery::kLength),
                                   block(layout_.lockstep, sunspec::lockstep::kLength));
}

DeviceReading ModbusDevice::read() {
  namespace ss = sunspec;
  const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                           std::chrono::duration<double>(options_.timeout));
  ++counters_.reads;
  const auto poll = std::chrono::duration_cast<Clock::duration>(
      std::chrono::duration<double>(options_.poll_interval));
  // Step (4 registers) then PlantTm (4): vendor offsets 8..15.
  const auto read_clock = [this] {
    const auto v = read_registers(layout_.lockstep + ss::lockstep::kStep, 8);
    return std::pair{ss::decode_uint64(std::span(v).first<4>()),
                     ss::decode_uint64(std::span(v).subspan(4).first<4>())};
  };
  for (;;) {
    const auto reading = with_retry(deadline, "read", [&]() -> std::optional<DeviceReading> {
      const auto [step, time_us] = read_clock();
      if (scales_.lock_step && step <= last_ack_) return std::nullopt;
      const auto ac = read_registers(layout_.measurement + ss::measurement::kW, 7);
      const auto soc = read_registers(layout_.battery + ss::battery::kSoC, 1);
      if (!scales_.lock_step && read_clock().second != time_us) {
        ++counters_.torn_reads;
        return std::nullopt;
      }
      DeviceReading r;
      r.measurement =
          ss::decode_measurement(ac[ss::measurement::kW - ss::measurement::kW],
                                 ac[ss::measurement::kVar - ss::measurement::kW],
                                 ac[ss::measurement::kLNV - ss::measurement::kW], soc[0], scales_);
      r.plant_time = static_cast<double>(time_us) * 1e-6;
      r.step = scales_.lock_step ? step : 0;
      return r;
    });
    if (reading) return *reading;
    if (Clock::now() >= deadline)
      throw RunFailure(
          scales_.lock_step
              ? fmt::format("{}: no plant step after {} within {} s (lock-step: is every agent "
                            "acknowledging?)",
                            where(), last_ack_, options_.timeout)
              : fmt::format("{}: no consistent reading within {} s", where(), options_.timeout));
    if (scales_.lock_step) ++counters_.step_polls;
    std::this_thread::sleep_for(poll);
  }
}

void ModbusDevice::write(const SetPoints& set_points, std::uint64_t step) {
  namespace ss = sunspec;
  if (!std::isfinite(set_points.vn) || !std::isfinite(set_points.q) || !std::isfinite(set_points.p))
    throw RunFailure(where() + ": refusing to write non-finite set points");
  const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                           std::chrono::duration<double>(options_.timeout));
  ++counters_.writes;
  const ss::RawSetPoints raw = ss::encode_set_points(set_points, scales_);
  std::uint16_t vendor[6] = {raw.vnset[0], raw.vnset[1]};
  ss::encode_uint64(scales_.lock_step ? step : 0, std::span(vendor).subspan(2).first<4>());
  with_retry(deadline, "write", [&] {
    write_registers(layout_.controls + ss::controls::kWSet, raw.wset);
    write_registers(layout_.controls + ss::controls::kVarSet, raw.varset);
    write_registers(layout_.lockstep + ss::lockstep::kVnSet, vendor);  // VnSet, StepAck: last
    return 0;
  });
  if (scales_.lock_step) last_ack_ = std::max(last_ack_, step);
}

std::optional<SetPoints> ModbusDevice::read_set_points() {
  namespace ss = sunspec;
  const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                           std::chrono::duration<double>(options_.timeout));
  return with_retry(deadline, "read set points", [&] {
    ss::RawSetPoints raw{};
    const auto w = read_registers(layout_.controls + ss::controls::kWSet, 2);
    const auto q = read_registers(layout_.controls + ss::controls::kVarSet, 2);
    const auto v = read_registers(layout_.lockstep + ss::lockstep::kVnSet, 2);
    std::copy_n(w.begin(), 2, raw.wset);
    std::copy_n(q.begin(), 2, raw.varset);
    std::copy_n(v.begin(), 2, raw.vnset);
    return ss::decode_set_points(raw, scales_);
  });
}

}  // namespace perron::runtime
