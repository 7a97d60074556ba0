#include "perron/comm/channels.hpp"

#include <fmt/format.h>

#include <cmath>

#include "perron/error.hpp"

namespace perron::comm {

std::optional<LossModel> parse_loss_model(std::string_view name) {
  if (name == "bernoulli") return LossModel::kBernoulli;
  if (name == "gilbert-elliott") return LossModel::kGilbertElliott;
  return std::nullopt;
}

const char* to_string(LossModel model) {
  return model == LossModel::kBernoulli ? "bernoulli" : "gilbert-elliott";
}

void ChannelOptions::validate() const {
  if (!std::isfinite(delay) || delay < 0.0) {
    throw InputError(fmt::format("delay must be finite and >= 0 (s), got {}", delay));
  }
  if (!std::isfinite(delay_jitter) || delay_jitter < 0.0) {
    throw InputError(fmt::format("delay_jitter must be finite and >= 0 (s), got {}", delay_jitter));
  }
  if (!(loss >= 0.0 && loss < 1.0)) {
    throw InputError(fmt::format("loss must be in [0, 1), got {}", loss));
  }
  if (!std::isfinite(burst_length) || !(burst_length >= 1.0)) {
    throw InputError(
        fmt::format("burst_length must be finite and >= 1 (messages), got {}", burst_length));
  }
  if (loss_model == LossModel::kGilbertElliott && good_to_bad() > 1.0) {
    throw InputError(fmt::format(
        "loss {} needs burst_length >= loss / (1 - loss) = {} with gilbert-elliott, got {}", loss,
        loss / (1.0 - loss), burst_length));
  }
}

double ChannelOptions::good_to_bad() const { return loss * bad_to_good() / (1.0 - loss); }

namespace {
std::uint64_t splitmix64(std::uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}
}  // namespace

std::uint64_t link_seed(std::uint64_t seed, NodeIndex source, NodeIndex target) {
  const std::uint64_t link =
      (static_cast<std::uint64_t>(static_cast<std::uint32_t>(source)) << 32) |
      static_cast<std::uint32_t>(target);
  return splitmix64(splitmix64(seed) ^ splitmix64(link ^ 0x6c696e6b00000000ULL));
}

Channel::Channel(const ChannelOptions& options, std::uint64_t seed, NodeIndex source,
                 NodeIndex target)
    : options_(options), state_(link_seed(seed, source, target)) {
  options_.validate();
  // Start in the stationary distribution: P(B) = p.
  if (options_.loss_model == LossModel::kGilbertElliott) bad_ = unit() < options_.loss;
}

// SplitMix64 as a generator: the state advances by the golden-ratio increment and the output
// is its mix; the top 53 bits give an exact uniform double in [0, 1).
double Channel::unit() {
  state_ += 0x9e3779b97f4a7c15ULL;
  std::uint64_t z = state_;
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return static_cast<double>((z ^ (z >> 31)) >> 11) * 0x1.0p-53;
}

std::optional<double> Channel::transmit(const AgentMessage&, double send_time) {
  ++counters_.sent;
  bool lost = false;
  if (options_.loss_model == LossModel::kBernoulli) {
    lost = options_.loss > 0.0 && unit() < options_.loss;
  } else {
    // The state of this message: the chain steps once per message from the previous state.
    if (counters_.sent > 1) {
      const double u = unit();
      bad_ = bad_ ? !(u < options_.bad_to_good()) : u < options_.good_to_bad();
    }
    lost = bad_;
  }
  // The delay draw happens for every message (lost or not), so that the loss pattern and the
  // delays of one link are two fixed functions of its stream position.
  const double extra = options_.delay_jitter > 0.0 ? options_.delay_jitter * unit() : 0.0;
  if (lost) {
    ++counters_.lost;
    return std::nullopt;
  }
  return send_time + options_.delay + extra;
}

}  // namespace perron::comm
