#pragma once
// Imperfect links for the agent-level simulator: constant or random delay and Bernoulli or
// bursty (Gilbert-Elliott) loss, one Channel (a LinkModel of link.hpp) per directed link j -> i.
//
// Delay. A message sent at t arrives at  t + d + J U,  U ~ uniform[0, 1) drawn per message,
// d = `delay`, J = `delay_jitter`. With J > 0 a later message can overtake an earlier one; the
// mailbox rejects the older one when it arrives (mailbox.hpp), as a receiver must.
//
// Loss. Bernoulli: each message is lost independently with probability p = `loss`.
// Gilbert-Elliott (the two-state Markov chain of Gilbert 1960 / Elliott 1963, in its common
// simplified form: every message is lost in the Bad state B, none in the Good state G), advanced
// once per message sent on the link:
//     P(G -> B) = a,  P(B -> G) = r.
// A burst (a run of B) has geometric length with mean 1/r = L (`burst_length`, messages), and the
// stationary loss rate is  pi_B = a / (a + r) = p; so  r = 1/L,  a = p r / (1 - p),  which needs
// a <= 1, i.e. p <= L / (L + 1) (validate() names the bound). The chain starts in its
// stationary distribution, so the loss rate is p from the first message. L = 1/(1 - p) gives
// a = p and r = 1 - p: memoryless, i.e. Bernoulli again (tests/channel_test.cc checks the
// rate, the mean burst length and the lag-one correlation 1 - a - r against the parameters).
//
// Determinism: each channel owns its generator (SplitMix64, Steele-Lea-Flood 2014: 8 bytes of
// state, so a 10^4-agent fleet's links cost nothing to hold; std::mt19937_64 would be 2.5 kB
// per link), seeded from (seed, j, i) by link_seed, so the
// draws of one link never depend on how many messages other links carried, or in which order or
// on which thread links are evaluated. Draws are mapped to doubles by our own exact formula
// (top 53 bits), not by <random>'s distributions, which differ between standard libraries.
#include <cstdint>
#include <optional>
#include <string_view>

#include "perron/comm/link.hpp"

namespace perron::comm {

enum class LossModel { kBernoulli, kGilbertElliott };

// "bernoulli" | "gilbert-elliott"; nullopt otherwise.
std::optional<LossModel> parse_loss_model(std::string_view name);
const char* to_string(LossModel model);

struct ChannelOptions {
  double delay = 0.0;         // d, s, >= 0
  double delay_jitter = 0.0;  // J, s, >= 0: uniform extra delay in [0, J)
  double loss = 0.0;          // p in [0, 1): long-run fraction of messages lost
  LossModel loss_model = LossModel::kBernoulli;
  double burst_length = 1.0;  // L >= 1, mean messages per loss burst (Gilbert-Elliott only)
  // Throws InputError naming the field and the violated constraint.
  void validate() const;
  // Gilbert-Elliott transition probabilities (a = P(G->B), r = P(B->G)) for these options.
  double good_to_bad() const;
  double bad_to_good() const { return 1.0 / burst_length; }
};

// The generator seed of link source -> target under simulation seed `seed` (splitmix64 of the
// three, so neighbouring links get unrelated streams).
std::uint64_t link_seed(std::uint64_t seed, NodeIndex source, NodeIndex target);

struct ChannelCounters {
  std::uint64_t sent = 0, lost = 0;
};

class Channel final : public LinkModel {
 public:
  Channel(const ChannelOptions& options, std::uint64_t seed, NodeIndex source, NodeIndex target);
  std::optional<double> transmit(const AgentMessage& message, double send_time) override;
  bool bad() const { return bad_; }  // Gilbert-Elliott state after the last message
  const ChannelCounters& counters() const { return counters_; }
  const ChannelOptions& options() const { return options_; }

 private:
  double unit();  // uniform [0, 1) from the top 53 bits of the engine
  ChannelOptions options_;
  std::uint64_t state_;
  bool bad_ = false;
  ChannelCounters counters_;
};

}  // namespace perron::comm
