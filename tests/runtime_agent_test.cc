// An agent process's loop (run_agent, on a thread) against a test that plays its designer and
// its neighbour over real CurveZMQ sockets on 127.0.0.1: malformed, wrong-version, truncated,
// oversized, non-finite, replayed, out-of-order, impostor and unauthenticated messages are
// rejected and counted by reason, and the agent keeps running to its horizon.
#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <thread>

#include "perron/comm/codec.hpp"
#include "perron/comm/model_rows.hpp"
#include "perron/runtime/agent_process.hpp"
#include "perron/runtime/designer_process.hpp"
#include "perron/runtime/wire.hpp"
#include "perron/runtime/zmq_transport.hpp"
#include "perron/scenario.hpp"

namespace perron::runtime {
namespace {

namespace fs = std::filesystem;

// A port the kernel considers free now (bound by a transport, then released).
std::string free_endpoint() {
  ZmqTransportOptions o;
  o.curve = false;
  ZmqTransport t(o);
  return t.endpoint();
}

TEST(RuntimeAgent, RejectsAndCountsBadMessagesAndKeepsRunning) {
  const fs::path dir = fs::temp_directory_path() / ("perron-agent-" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  const std::string ea = free_endpoint(), eb = free_endpoint(), ed = free_endpoint();
  const std::string text = R"(
[scenario]
duration = 1.5
[[agent]]
id = "A"
kappa = 1.1
droop_q = 0.5
inv_capacity = 0.5
leader = true
[[agent]]
id = "B"
kappa = 1.0
droop_q = 0.25
inv_capacity = 0.25
[[link]]
from = "A"
to = "B"
[[link]]
from = "B"
to = "A"
[runtime]
period = 0.01
lock_step = false
keys = "keys"
staleness_timeout = 0.5
[runtime.endpoints]
A = ")" + ea + R"("
B = ")" + eb + R"("
designer = ")" + ed + "\"\n";
  const Fleet fleet = parse_fleet(text, (dir / "fleet.toml").string());
  const CurveKeyPair ka = generate_curve_keypair(), kb = generate_curve_keypair(),
                     kd = generate_curve_keypair(), stranger = generate_curve_keypair();
  write_key_pair(fleet.keys_dir(), "A", ka);
  write_key_pair(fleet.keys_dir(), "B", kb);
  write_key_pair(fleet.keys_dir(), kDesignerName, kd);

  const auto serve = [](const std::string& bind, const CurveKeyPair& own) {
    ZmqTransportOptions o;
    o.bind = bind;
    o.own_key = own;
    o.allowed_keys = {};
    return o;
  };
  ZmqTransportOptions ob = serve(eb, kb), od = serve(ed, kd);
  ob.allowed_keys = {ka.public_key};
  od.allowed_keys = {ka.public_key};
  ZmqTransport b(ob), designer(od);
  b.add_peer(ea, ka.public_key);
  designer.add_peer(ea, ka.public_key);
  ZmqTransport intruder(serve("tcp://127.0.0.1:*", stranger));
  intruder.add_peer(ea, ka.public_key);

  std::atomic<bool> stop{false};
  AgentRunOptions options;
  options.log = dir / "agent-A.csv";
  options.startup_timeout = 10.0;
  AgentStats stats;
  std::thread agent([&] { stats = run_agent(fleet, 0, options, stop); });

  const ClosedLoopModel model = scenario_model(fleet.scenario);
  RowMessage row;
  row.revision = 1;
  row.row = design_present_row(model, 0, {true, true});
  row.incarnations = {7};
  const std::vector<std::uint8_t> row_bytes = encode_row(row);
  // Until A has its row and talks to B.
  std::vector<ReceivedBytes> got;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  while (got.empty() && std::chrono::steady_clock::now() < deadline) {
    designer.send(ea, row_bytes);
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    b.poll(got);
  }
  ASSERT_FALSE(got.empty());

  const auto send_b = [&](std::span<const std::uint8_t> bytes) {
    for (int k = 0; k < 200 && !b.send(ea, bytes); ++k)
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
  };
  const auto message = [&](std::uint64_t sequence) {
    return comm::encode(
        AgentMessage{1.0, 0.1, 0.05, 0.2, MessageStamp{1, sequence, steady_seconds()}});
  };
  for (std::uint64_t s = 1; s <= 20; ++s) {
    send_b(message(s));
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  const comm::EncodedMessage last = message(21);
  send_b(last);
  send_b(last);         // replayed
  send_b(message(10));  // out of order
  comm::EncodedMessage bad = message(30);
  bad[0] = 0x00;  // not a perron message
  send_b(bad);
  bad = message(31);
  bad[2] = 9;  // another version
  send_b(bad);
  const comm::EncodedMessage whole = message(32);
  send_b(std::span(whole).first(40));            // truncated
  const comm::EncodedMessage m33 = message(33);  // one array: begin and end of the same object
  std::vector<std::uint8_t> longer(m33.begin(), m33.end());
  longer.push_back(0);
  send_b(longer);  // oversized for the codec
  AgentMessage nan_message{std::nan(""), 0, 0, 0, MessageStamp{1, 34, steady_seconds()}};
  send_b(comm::encode(nan_message));
  // A message claiming to be B's from the designer's (authenticated) key.
  designer.send(ea, message(40));
  // A row from B's key: only the designer may send rows.
  send_b(row_bytes);
  // A message claiming to come from agent 5, which is no in-neighbour.
  send_b(comm::encode(AgentMessage{1, 0, 0, 0, MessageStamp{5, 1, steady_seconds()}}));
  // An unknown key never gets through.
  for (int k = 0; k < 100; ++k) {
    intruder.send(ea, message(50));
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  agent.join();

  EXPECT_FALSE(stats.stopped_by_signal);
  EXPECT_GE(stats.periods, 140u);  // ran to its 1.5 s horizon (151 periods less missed ones)
  EXPECT_EQ(stats.periods + stats.missed_periods, 151u);
  EXPECT_GE(stats.accepted, 21u);
  const auto count = [&](const char* why) {
    const auto it = stats.rejected.find(why);
    return it == stats.rejected.end() ? 0u : it->second;
  };
  EXPECT_EQ(count("replayed"), 1u);
  EXPECT_EQ(count("out_of_order"), 1u);
  EXPECT_EQ(count("unknown_kind"), 1u);
  EXPECT_EQ(count("wrong version"), 1u);
  EXPECT_EQ(count("truncated"), 1u);
  EXPECT_EQ(count("oversized"), 1u);
  EXPECT_EQ(count("non-finite payload"), 1u);
  EXPECT_EQ(count("sender_key_mismatch"), 1u);
  EXPECT_EQ(count("row_not_from_designer"), 1u);
  EXPECT_EQ(count("not_an_in_neighbour"), 1u);
  EXPECT_GE(stats.unauthenticated, 1u);
  EXPECT_EQ(stats.rows_installed, 1u);
  // The log has one row per period run.
  std::ifstream log(options.log);
  std::size_t lines = 0;
  for (std::string line; std::getline(log, line);) ++lines;
  EXPECT_EQ(lines, stats.periods + 1);
  fs::remove_all(dir);
}

TEST(RuntimeDesigner, FullRowsEqualTheModelsAndLeavesKeepThePerronProperty) {
  const ClosedLoopModel model = scenario_model(parse_scenario(paper_case_toml(), "paper"));
  const auto n = model.num_agents();
  const std::vector<comm::WeightRow> want = comm::weight_rows(model);
  std::vector<bool> all(n, true);
  for (NodeIndex i = 0; i < n; ++i) {
    const comm::WeightRow got = design_present_row(model, i, all);
    ASSERT_EQ(got.entries.size(), want[i].entries.size());
    for (std::size_t k = 0; k < got.entries.size(); ++k) {
      EXPECT_EQ(got.entries[k].sender, want[i].entries[k].sender);
      EXPECT_NEAR(got.entries[k].voltage, want[i].entries[k].voltage, 1e-15);
      EXPECT_NEAR(got.entries[k].reactive, want[i].entries[k].reactive, 1e-15);
      EXPECT_NEAR(got.entries[k].power, want[i].entries[k].power, 1e-15);
    }
  }
  // Agent 1 (B2) gone: every present row still satisfies sum_j (w_ij / l) v_j = v_i over the
  // present senders, per loop (the design equation of weights.hpp, divided by l).
  std::vector<bool> present = all;
  present[1] = false;
  for (NodeIndex i = 0; i < n; ++i) {
    if (!present[i]) continue;
    const comm::WeightRow r = design_present_row(model, i, present);
    double sv = 0, sq = 0, sp = 0;
    for (const auto& e : r.entries) {
      EXPECT_NE(e.sender, 1);
      sv += e.voltage * model.agents[e.sender].kappa;
      sq += e.reactive / model.agents[e.sender].droop_q;
      sp += e.power / model.agents[e.sender].inv_capacity;
    }
    if (r.entries.empty()) continue;
    EXPECT_NEAR(sv, model.agents[i].kappa, 1e-14);
    EXPECT_NEAR(sq, 1 / model.agents[i].droop_q, 1e-14);
    EXPECT_NEAR(sp, 1 / model.agents[i].inv_capacity, 1e-14);
  }
}

TEST(RuntimeWire, RowsAndAnnouncementsRoundTripAndRefuseBadBytes) {
  RowMessage m;
  m.revision = 9;
  m.row.receiver = 2;
  m.row.entries = {{0, 0.5, 0.25, 1.5}, {3, 0.125, 2.0, 0.0}};
  m.incarnations = {11, 12};
  const auto bytes = encode_row(m);
  EXPECT_EQ(bytes.size(), kRowHeaderSize + 2 * kRowEntrySize);
  EXPECT_EQ(message_kind(bytes), MessageKind::kRow);
  const auto back = decode_row(bytes);
  ASSERT_TRUE(back);
  EXPECT_EQ(back->revision, 9u);
  EXPECT_EQ(back->row.entries[1].sender, 3);
  EXPECT_EQ(back->row.entries[1].reactive, 2.0);
  EXPECT_EQ(back->incarnations, m.incarnations);
  std::string why;
  for (std::size_t cut = 0; cut < bytes.size(); ++cut)
    EXPECT_FALSE(decode_row(std::span(bytes).first(cut), &why)) << cut;
  auto bad = bytes;
  bad[24] = 2;  // first sender == receiver
  EXPECT_FALSE(decode_row(bad, &why));
  bad = bytes;
  bad[24 + 32 + 31] = 0xff;  // a NaN weight
  EXPECT_FALSE(decode_row(bad, &why));

  const Announcement a{Announcement::kAlive, 4, 77, 5, 12.5};
  const auto ab = encode_announcement(a);
  EXPECT_EQ(ab.size(), kAnnouncementSize);
  const auto ad = decode_announcement(ab);
  ASSERT_TRUE(ad);
  EXPECT_EQ(ad->agent, 4);
  EXPECT_EQ(ad->incarnation, 77u);
  EXPECT_EQ(ad->sequence, 5u);
  auto abad = ab;
  abad[3] = 3;
  EXPECT_FALSE(decode_announcement(abad));
  EXPECT_FALSE(decode_announcement(std::span(ab).first(31)));
  // A seeded fuzz run: random bytes never decode to something invalid, never crash.
  std::uint64_t state = 12345;
  for (int k = 0; k < 20000; ++k) {
    std::vector<std::uint8_t> r(k % 120);
    for (auto& x : r) {
      state = state * 6364136223846793005ull + 1442695040888963407ull;
      x = static_cast<std::uint8_t>(state >> 56);
    }
    if (k % 3 == 0 && r.size() >= 2) r[0] = 0x50, r[1] = (k % 2) ? 0x57 : 0x41;
    if (const auto row = decode_row(r)) EXPECT_NO_THROW(row->row.validate());
    if (const auto ann = decode_announcement(r)) EXPECT_GE(ann->agent, 0);
  }
}

}  // namespace
}  // namespace perron::runtime

namespace perron::runtime {
namespace {

TEST(RuntimeFleet, RuntimeTableParsedAndScenarioLinesKept) {
  const std::string scenario(paper_case_toml());
  const Fleet f =
      parse_fleet(scenario +
                      "\n[runtime]\nperiod = 0.02\nlock_step = false\n"
                      "base_port = 40000\n[runtime.endpoints]\nB3 = \"tcp://10.0.0.7:5\"\n",
                  "/x/fleet.toml");
  EXPECT_EQ(f.runtime.period, 0.02);
  EXPECT_FALSE(f.runtime.lock_step);
  EXPECT_EQ(f.endpoint(0), "tcp://127.0.0.1:40001");
  EXPECT_EQ(f.endpoint(2), "tcp://10.0.0.7:5");
  EXPECT_EQ(f.endpoint(-1), "tcp://127.0.0.1:40000");
  EXPECT_EQ(f.keys_dir(), std::filesystem::path("/x/keys"));
  EXPECT_EQ(f.scenario.agents.size(), 4u);
  const auto line_of_error = [](const std::string& text) {
    try {
      parse_fleet(text, "f.toml");
    } catch (const InputError& e) {
      return e.line();
    }
    return -1;
  };
  // [runtime] before the scenario's tables: an unknown runtime key and a bad scenario value both
  // name their own lines.
  EXPECT_EQ(line_of_error("[runtime]\nperiod = 0.01\nperoid = 1\n" + scenario), 3);
  EXPECT_EQ(line_of_error("[runtime]\nperiod = -1\n" + scenario), 1);
  EXPECT_EQ(line_of_error("[runtime]\ndevice = \"serial\"\n" + scenario), 2);
  std::string bad = "[runtime]\nperiod = 0.01\n" + scenario;
  const std::size_t at = bad.find("kappa = 1.12");
  bad.replace(at, 12, "kappa = -1.0");
  const int want = 1 + static_cast<int>(std::count(bad.begin(), bad.begin() + at, '\n'));
  EXPECT_EQ(line_of_error(bad), want);
}

}  // namespace
}  // namespace perron::runtime
