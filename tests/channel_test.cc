// Channels (comm/channels.hpp) against their parameters:
//   - Gilbert-Elliott: the loss rate, the mean burst length and the lag-one autocorrelation
//     of the loss indicator match p, L and 1 - a - r (a = p r / (1 - p), r = 1 / L) within a
//     few standard errors of the Markov chain's estimators (property over random p, L, seed);
//   - Bernoulli: rate p, lag-one correlation 0;
//   - delays lie in [d, d + J) with mean d + J / 2; arrival >= send (causality);
//   - one link's draws depend only on (seed, source, target), not on other links' traffic;
//   - invalid options are refused, naming the field.
#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "perron/comm/channels.hpp"
#include "perron/error.hpp"
#include "rapidcheck_support.hpp"

namespace perron::comm {
namespace {

struct LossStats {
  double rate = 0, mean_burst = 0, lag1 = 0;
  std::size_t bursts = 0;
};

LossStats loss_stats(Channel& c, int n) {
  std::vector<int> lost(static_cast<std::size_t>(n));
  for (int k = 0; k < n; ++k) lost[static_cast<std::size_t>(k)] = c.transmit({}, k) ? 0 : 1;
  LossStats s;
  double sum = 0;
  for (int x : lost) sum += x;
  s.rate = sum / n;
  for (int k = 0; k < n; ++k)
    if (lost[static_cast<std::size_t>(k)] && (k == 0 || !lost[static_cast<std::size_t>(k - 1)]))
      ++s.bursts;
  s.mean_burst = s.bursts ? sum / static_cast<double>(s.bursts) : 0;
  double c0 = 0, c1 = 0;
  for (int k = 0; k < n; ++k) {
    const double d = lost[static_cast<std::size_t>(k)] - s.rate;
    c0 += d * d;
    if (k > 0) c1 += d * (lost[static_cast<std::size_t>(k - 1)] - s.rate);
  }
  s.lag1 = c0 > 0 ? c1 / c0 : 0;
  return s;
}

PERRON_RC_PROP(Channel, GilbertElliottStatisticsMatchTheirParameters, 8201, 25, ()) {
  ChannelOptions o;
  o.loss_model = LossModel::kGilbertElliott;
  o.loss = *rc::gen::inRange(5, 60) / 100.0;
  // L >= p / (1 - p) is required; draw L in [max(1, that), 8].
  const double l_min = std::max(1.0, o.loss / (1.0 - o.loss));
  o.burst_length = l_min + (*rc::gen::inRange(0, 1000) / 1000.0) * (8.0 - l_min);
  const auto seed = *rc::gen::arbitrary<std::uint32_t>();
  Channel c(o, seed, 3, 7);
  const int n = 200000;
  const LossStats s = loss_stats(c, n);
  const double a = o.good_to_bad(), r = o.bad_to_good(), rho = 1 - a - r;
  // Standard error of the mean of a stationary two-state chain: sqrt(p(1-p)/n (1+rho)/(1-rho)).
  const double se_rate = std::sqrt(o.loss * (1 - o.loss) / n * (1 + rho) / (1 - rho));
  RC_ASSERT(std::abs(s.rate - o.loss) < 6 * se_rate);
  // Burst lengths are geometric with mean L and standard deviation sqrt(1 - r) / r.
  const double se_burst = std::sqrt(1 - r) / r / std::sqrt(static_cast<double>(s.bursts));
  RC_ASSERT(std::abs(s.mean_burst - o.burst_length) < 6 * se_burst + 1e-12);
  // The loss indicator of a two-state chain has autocorrelation rho^k; Bartlett's formula for
  // autocorrelations rho^k gives the lag-one estimator's variance (1 - rho^2) / n, its bias is
  // O(1/n). 8 standard errors: a wrong chain (e.g. Bernoulli, rho = 0) is many more away.
  RC_ASSERT(std::abs(s.lag1 - rho) < 8 * std::sqrt((1 - rho * rho) / n) + 10.0 / n);
}

TEST(Channel, BernoulliLossIsMemorylessWithRateP) {
  for (const double p : {0.1, 0.3, 0.5}) {
    ChannelOptions o;
    o.loss = p;
    Channel c(o, 8202, 0, 1);
    const int n = 200000;
    const LossStats s = loss_stats(c, n);
    EXPECT_NEAR(s.rate, p, 6 * std::sqrt(p * (1 - p) / n));
    EXPECT_NEAR(s.lag1, 0.0, 6 / std::sqrt(static_cast<double>(n)));
    EXPECT_NEAR(s.mean_burst, 1 / (1 - p), 0.05 / (1 - p));
    EXPECT_EQ(c.counters().sent, static_cast<std::uint64_t>(n));
  }
}

TEST(Channel, DelaysAreUniformOnTheirIntervalAndCausal) {
  ChannelOptions o;
  o.delay = 0.05;
  o.delay_jitter = 0.02;
  Channel c(o, 8203, 4, 2);
  const int n = 100000;
  double sum = 0;
  for (int k = 0; k < n; ++k) {
    const double t = 0.01 * k;
    const auto at = c.transmit({}, t);
    ASSERT_TRUE(at);
    const double d = *at - t;
    ASSERT_GE(*at, t);
    ASSERT_GE(d, o.delay - 1e-12);
    ASSERT_LT(d, o.delay + o.delay_jitter + 1e-12);
    sum += d;
  }
  // Uniform on [d, d + J): mean d + J/2, standard deviation J / sqrt(12).
  EXPECT_NEAR(sum / n, o.delay + o.delay_jitter / 2, 6 * o.delay_jitter / std::sqrt(12.0 * n));
  ChannelOptions ideal;
  Channel i(ideal, 1, 0, 1);
  EXPECT_EQ(i.transmit({}, 2.5), 2.5);
}

TEST(Channel, OneLinksDrawsDependOnlyOnItsSeedAndEnds) {
  ChannelOptions o;
  o.loss = 0.3;
  o.loss_model = LossModel::kGilbertElliott;
  o.burst_length = 3;
  o.delay_jitter = 0.01;
  Channel a(o, 99, 1, 2), b(o, 99, 1, 2), other(o, 99, 2, 1), reseeded(o, 100, 1, 2);
  int differ_other = 0, differ_seed = 0;
  for (int k = 0; k < 1000; ++k) {
    // `other` and `reseeded` carry traffic in between: a's and b's draws must not change.
    if (k % 3 == 0) other.transmit({}, k);
    const auto x = a.transmit({}, k), y = b.transmit({}, k);
    ASSERT_EQ(x.has_value(), y.has_value());
    if (x) ASSERT_EQ(*x, *y);
    differ_other += other.transmit({}, k).has_value() != x.has_value();
    differ_seed += reseeded.transmit({}, k).has_value() != x.has_value();
  }
  EXPECT_GT(differ_other, 50);
  EXPECT_GT(differ_seed, 50);
  EXPECT_NE(link_seed(1, 2, 3), link_seed(1, 3, 2));
}

TEST(Channel, InvalidOptionsAreRefused) {
  auto refused = [](ChannelOptions o, const char* field) {
    try {
      o.validate();
      ADD_FAILURE() << "accepted " << field;
    } catch (const InputError& e) {
      EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << e.what();
    }
  };
  ChannelOptions o;
  o.delay = -1;
  refused(o, "delay");
  o = {};
  o.delay_jitter = NAN;
  refused(o, "delay_jitter");
  o = {};
  o.loss = 1.0;
  refused(o, "loss");
  o = {};
  o.burst_length = 0.5;
  refused(o, "burst_length");
  o = {};
  o.loss = 0.8;
  o.loss_model = LossModel::kGilbertElliott;
  o.burst_length = 2;  // needs >= 4
  refused(o, "burst_length");
  EXPECT_EQ(parse_loss_model("gilbert-elliott"), LossModel::kGilbertElliott);
  EXPECT_FALSE(parse_loss_model("gilbert"));
}

}  // namespace
}  // namespace perron::comm
