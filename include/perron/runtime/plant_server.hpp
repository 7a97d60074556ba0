#pragma once
// `perron plant`: a fleet's plant served as one SunSpec Modbus TCP server per BESS (the map of
// sunspec.hpp), integrated in real time or in lock-step.
//
// The plant is any FleetPlant (plant.hpp): the abstract plant (AbstractFleetPlant,
// closed_loop.hpp) today, the network plant when it exists; the server only calls measure() and
// derivative(). Over a period the device moves from its last set points to the newly written
// ones, by a linear ramp (default; the agent-level simulator's zero-order hold on the rates) or
// at once (ramp = false), and the plant's own state x (the SoC block for the abstract plant) is
// integrated by classical Runge-Kutta 4:
//     dx/dt = f(x, u(t) + d),   y = h(x, u + d),
// u the agents' set points, d the load offsets: a load step (dP, dQ) at time t_e is
// picked up by the primary droop at once (plant.hpp, AbstractPlant::pick_up_load), so from t_e
// on the device delivers Q = Q_set + dQ and P = P_set + dP, and V = Vn - KQ Q drops by KQ dQ. The
// integration is split at t_e. For the abstract plant, dE/dt = -KP P(t) / T is linear in t over
// a period, so RK4 is exact: E(t + h) = E(t) - h KP (P_k + P_{k+1}) / (2 T) with the ramp.
//
//   real time:  one period of plant time per period of wall time (steady clock); Step = 0.
//   lock-step:  the plant publishes step k (k = 1 at t = 0) and advances one period only when
//               every agent has acknowledged k (StepAck >= k, written after its set points);
//               then publishes k + 1 at t = k h. Reproducible: the run does not depend on timing.
//               An agent whose connection has gone (its process died) is not waited for until
//               it reconnects; its device holds its last set points. Every agent is waited for
//               until its first connection, and with none connected the plant waits.
//
// Threads: one per BESS server (a select loop over the listening socket and up to
// max_connections clients, 50 ms ticks), one for the plant. Every request is answered under
// the plant's lock, so a reading never mixes two periods. Malformed requests get Modbus
// exception responses (libmodbus: unknown function -> ILLEGAL_FUNCTION, outside the map ->
// ILLEGAL_DATA_ADDRESS; here: a write to a read-only register -> ILLEGAL_DATA_ADDRESS, a
// set point written as "not implemented" or a StepAck above the published Step ->
// ILLEGAL_DATA_VALUE); a client that sends garbage is disconnected. request_stop() ends every
// thread within ~0.2 s; once the plant has finished by itself the servers answer for `linger`
// seconds more, or until their clients have gone.
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include "perron/plant.hpp"
#include "perron/runtime/sunspec.hpp"
#include "perron/scenario.hpp"

namespace perron::runtime {

struct PlantServerOptions {
  std::string host = "127.0.0.1";
  // BESS i is served on port_base + i. 0: every server on an ephemeral port (tests; ports()).
  int port_base = 15020;
  double period = 0.01;  // s, the plant's step h
  bool lock_step = false;
  // How the device follows a new set point: a linear ramp over one period from where it stood
  // (true: sp(t) = sp_k + (t - t_k) (sp_{k+1} - sp_k) / h, the agent-level simulator's
  // zero-order hold on the rates, an inverter ramping at |dsp| / h) or a step (false).
  bool ramp = true;
  double duration = 10.0;  // s of plant time; the plant stops by itself once it has reached it
  // Lock-step: wall seconds a step may wait for its acknowledgements before the plant gives up
  // (stops, outcome.failure names the agents it waited for).
  double lock_step_timeout = 30.0;
  int max_connections = 8;  // per BESS server
  // After the plant has finished, a server keeps answering for this long (s), or until its
  // clients have gone, so that agents can read the last step and stop by themselves.
  double linger = 2.0;
  sunspec::MapSettings map;
  // Throws InputError naming the violated constraint.
  void validate() const;
};

// A load step at one agent's bus (Event kLoad of the scenario).
struct LoadStep {
  double time = 0.0;
  NodeIndex agent = 0;
  double dP = 0.0, dQ = 0.0;
};

struct PlantOutcome {
  bool completed = false;                      // reached `duration`
  std::string failure;                         // why not (lock-step stall), empty otherwise
  double end_time = 0.0;                       // plant time at the end
  std::uint64_t steps = 0;                     // periods integrated
  std::uint64_t requests = 0, exceptions = 0;  // Modbus requests served, exception replies
  std::uint64_t late_periods = 0;  // real time: periods that started after their wall time
};

// The plant of a fleet and its initial condition.
struct PlantSetup {
  const FleetPlant* plant = nullptr;  // not owned
  std::vector<std::string> ids;       // one per agent
  std::vector<double> plant_state;    // the plant's own state x(0), size plant->state_size()
  std::vector<SetPoints> set_points;  // u(0), one per agent
  std::vector<LoadStep> loads;
  std::vector<double> capacity_wh;  // nameplate per agent (802 WHRtg); NaN: not implemented
};

class PlantServer {
 public:
  // Validates the setup (sizes, finite values, load agents in range) with InputError.
  PlantServer(PlantSetup setup, PlantServerOptions options);
  ~PlantServer();  // stops
  PlantServer(const PlantServer&) = delete;
  PlantServer& operator=(const PlantServer&) = delete;

  // Binds every server (RunFailure naming the port when it cannot) and starts the threads.
  void start();
  // Asks every thread to stop (thread-safe; not async-signal-safe: call it from a thread).
  void request_stop();
  // Waits until the plant has finished (duration reached, stall, or request_stop) and every
  // thread has ended. Returns the outcome.
  PlantOutcome wait();
  // Waits at most `seconds`; true when the plant has finished (then wait() returns at once).
  bool wait_for(double seconds);

  const std::vector<int>& ports() const { return ports_; }
  std::uint64_t step() const;
  double plant_time() const;

  // The plant's log, one row per published step (lock-step) or period (real time): time, then
  // V, Q, Vn, E, P per agent, the column layout of `perron simulate`'s timeseries.csv (Q and P
  // as delivered, i.e. with the load offsets; Vn the written set point).
  std::string log_csv() const;

 private:
  struct Agent;
  void serve(std::size_t i);
  void run_plant();
  void advance(double h);  // under lock
  void publish();          // under lock
  void record();           // under lock
  void handle(std::size_t i, void* ctx, const std::uint8_t* query, int length);
  void thread_done();
  void connections_changed(std::size_t i, int delta);
  std::vector<SetPoints> effective_set_points() const;
  bool all_acknowledged() const;

  PlantSetup setup_;
  PlantServerOptions options_;
  std::vector<std::unique_ptr<Agent>> agents_;
  std::vector<int> ports_;
  std::vector<std::thread> threads_;
  std::thread plant_thread_;
  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::atomic<bool> stop_{false};
  std::atomic<bool> finished_{false};  // the plant thread has ended
  std::atomic<std::chrono::steady_clock::time_point> finished_at_{};
  std::mutex finished_mu_;
  std::condition_variable finished_cv_;
  int running_ = 0;  // threads still running (under finished_mu_)
  // Under mu_:
  std::vector<double> x_;
  double time_ = 0.0;
  std::uint64_t step_ = 0, steps_ = 0;
  std::size_t next_load_ = 0;
  std::vector<double> log_;  // rows of 1 + 5n
  PlantOutcome outcome_;
  bool started_ = false, joined_ = false;
};

// Everything `perron plant` serves for a scenario: the closed-loop model (which the abstract
// plant refers to), the abstract plant, and its setup (initial_state of the scenario: Vn, Q, P
// set points and the SoC; the scenario's load events; nameplate WHRtg = SBase T / (KP 3600)).
// A scenario with the network plant is refused (InputError) until that plant implements
// FleetPlant; it then drops in here.
class ScenarioPlant {
 public:
  ScenarioPlant(const Scenario& scenario, const sunspec::MapSettings& map);
  PlantSetup setup() const;

 private:
  ClosedLoopModel model_;
  std::unique_ptr<FleetPlant> plant_;
  PlantSetup setup_;
};

}  // namespace perron::runtime
