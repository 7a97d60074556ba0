#include "perron/runtime/transport.hpp"

#include <fmt/format.h>

#include <deque>
#include <map>
#include <mutex>
#include <utility>

#include "perron/error.hpp"

namespace perron::runtime {

struct LoopbackNetwork::Hub {
  LoopbackOptions options;
  std::mutex mutex;
  // Receiving queues by endpoint name; std::map so that nothing depends on hashing.
  std::map<std::string, std::deque<ReceivedBytes>, std::less<>> queues;
};

namespace {

class LoopbackTransport final : public Transport {
 public:
  LoopbackTransport(std::shared_ptr<LoopbackNetwork::Hub> hub, std::string name)
      : hub_(std::move(hub)), name_(std::move(name)) {}

  ~LoopbackTransport() override {
    const std::lock_guard lock(hub_->mutex);
    hub_->queues.erase(name_);
  }

  const std::string& endpoint() const override { return name_; }

  bool send(std::string_view to, std::span<const std::uint8_t> bytes) override {
    const std::lock_guard lock(hub_->mutex);
    if (bytes.size() > hub_->options.max_message_bytes) {
      ++counters_.oversized;
      return false;
    }
    const auto it = hub_->queues.find(to);
    if (it == hub_->queues.end()) {
      ++counters_.unknown_endpoint;
      return false;
    }
    if (it->second.size() >= hub_->options.max_queued) {
      ++counters_.queue_full;
      return false;
    }
    it->second.push_back(
        ReceivedBytes{name_, std::vector<std::uint8_t>(bytes.begin(), bytes.end())});
    ++counters_.sent;
    return true;
  }

  std::size_t poll(std::vector<ReceivedBytes>& out) override {
    const std::lock_guard lock(hub_->mutex);
    std::deque<ReceivedBytes>& queue = hub_->queues.at(name_);
    const std::size_t count = queue.size();
    for (ReceivedBytes& r : queue) out.push_back(std::move(r));
    queue.clear();
    counters_.received += count;
    return count;
  }

  TransportCounters counters() const override {
    const std::lock_guard lock(hub_->mutex);
    return counters_;
  }

 private:
  std::shared_ptr<LoopbackNetwork::Hub> hub_;
  std::string name_;
  TransportCounters counters_;  // guarded by hub_->mutex
};

}  // namespace

void LoopbackOptions::validate() const {
  if (max_message_bytes < 1) {
    throw InputError(
        fmt::format("loopback max_message_bytes must be >= 1, got {}", max_message_bytes));
  }
  if (max_queued < 1) {
    throw InputError(fmt::format("loopback max_queued must be >= 1, got {}", max_queued));
  }
}

LoopbackNetwork::LoopbackNetwork(LoopbackOptions options) : hub_(std::make_shared<Hub>()) {
  options.validate();
  hub_->options = options;
}

LoopbackNetwork::~LoopbackNetwork() = default;

std::unique_ptr<Transport> LoopbackNetwork::open(std::string name) {
  if (name.empty()) throw InputError("loopback endpoint name must not be empty");
  const std::lock_guard lock(hub_->mutex);
  if (!hub_->queues.try_emplace(name).second) {
    throw InputError("loopback endpoint '" + printable(name) + "' is already open");
  }
  return std::make_unique<LoopbackTransport>(hub_, std::move(name));
}

}  // namespace perron::runtime
