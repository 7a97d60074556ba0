#include "perron/comm/agent_controller.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <utility>

#include "perron/error.hpp"

namespace perron::comm {

void AgentControllerOptions::validate() const {
  require_positive(period, "period (s)");
  mailbox.validate();
}

AgentController::AgentController(NodeIndex id, const AgentParameters& parameters,
                                 const ControlGains& gains, WeightRow row, const SetPoints& initial,
                                 AgentControllerOptions options)
    : id_(id),
      parameters_(parameters),
      gains_(gains),
      options_(options),
      mailbox_(id, options.mailbox),
      held_(initial),
      next_(initial),
      sequence_(options.sequence_start) {
  options_.validate();
  set_row(std::move(row));
  counters_.rows_installed = 0;  // the initial row is not a re-design
}

ControllerStep AgentController::step(const Measurement& measurement, double now) {
  ControllerStep out;
  out.averages = mailbox_averages(mailbox_, row_, now, scratch_);
  out.message = make_message(parameters_, gains_, measurement);
  if (row_.entries.empty()) {
    // The self-loop design of an agent without in-neighbours (see the header).
    out.averages.averages = {out.message.v, out.message.q, out.message.p, out.message.ed};
  }
  out.rates = secondary_rates(parameters_, gains_, measurement, out.averages.averages);
  // Zero-order hold: the rate r_k is held over [t_k, t_k + h), so each set point (an
  // integrator of the law's output) advances by h r_k.
  const double h = options_.period;
  held_ = next_;
  next_.vn = held_.vn + h * out.rates.vn;
  next_.q = held_.q + h * out.rates.q;
  next_.p = held_.p + h * out.rates.p;
  rates_ = out.rates;
  last_step_ = now;

  out.message.stamp = MessageStamp{id_, ++sequence_, now};

  ++counters_.steps;
  counters_.missing_neighbours += out.averages.missing;
  counters_.max_age_used = std::max(counters_.max_age_used, out.averages.max_age);
  counters_.max_age_since_send_used =
      std::max(counters_.max_age_since_send_used, out.averages.max_age_since_send);
  return out;
}

SetPoints AgentController::set_points_at(double t) const {
  if (!last_step_) return held_;
  const double dt = std::clamp(t - *last_step_, 0.0, options_.period);
  return SetPoints{held_.vn + dt * rates_.vn, held_.q + dt * rates_.q, held_.p + dt * rates_.p};
}

void AgentController::set_row(WeightRow row) {
  if (row.receiver != id_) {
    throw InputError(fmt::format("weight row for agent {} given to agent {}", row.receiver, id_));
  }
  row.validate();
  row_ = std::move(row);
  ++counters_.rows_installed;
}

void AgentController::shift_set_points(const SetPoints& delta) {
  for (SetPoints* sp : {&held_, &next_}) {
    sp->vn += delta.vn;
    sp->q += delta.q;
    sp->p += delta.p;
  }
}

void AgentController::reset_set_points(const SetPoints& sp, double now) {
  held_ = next_ = sp;
  rates_ = {};
  last_step_ = now;
}

}  // namespace perron::comm
