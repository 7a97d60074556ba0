#include "perron/runtime/zmq_transport.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <future>
#include <map>
#include <mutex>
#include <thread>
#include <zmq.hpp>
#include <zmq_addon.hpp>

#include "perron/atomic_file.hpp"
#include "perron/error.hpp"

namespace perron::runtime {

namespace fs = std::filesystem;

// ---------------------------------------------------------------------------------------------
// Keys

CurveKeyPair generate_curve_keypair() {
  if (!zmq_has("curve")) throw RunFailure("libzmq was built without CURVE (libsodium)");
  std::array<char, 41> pub{}, sec{};
  if (zmq_curve_keypair(pub.data(), sec.data()) != 0)
    throw RunFailure(std::string("zmq_curve_keypair failed: ") + zmq_strerror(zmq_errno()));
  return {std::string(pub.data(), 40), std::string(sec.data(), 40)};
}

bool is_z85_key(std::string_view key) {
  if (key.size() != 40) return false;
  const std::string text(key);
  std::array<std::uint8_t, 32> raw{};
  return zmq_z85_decode(raw.data(), text.c_str()) != nullptr;
}

std::string curve_public_key(std::string_view secret_key) {
  if (!is_z85_key(secret_key)) throw InputError("a CurveZMQ secret key is 40 Z85 characters");
  const std::string sec(secret_key);
  std::array<char, 41> pub{};
  if (zmq_curve_public(pub.data(), sec.c_str()) != 0)
    throw RunFailure(std::string("zmq_curve_public failed: ") + zmq_strerror(zmq_errno()));
  return std::string(pub.data(), 40);
}

namespace {

// Writes `text` to `path` through a temporary created with `mode` (O_EXCL, so the secret is
// never, even briefly, in a file with wider permissions), fsync'ed, then renamed over `path`.
void write_private_file(const fs::path& path, const std::string& text, mode_t mode) {
  const fs::path tmp = path.string() + ".tmp-" + std::to_string(::getpid());
  ::unlink(tmp.c_str());
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, mode);
  if (fd < 0) throw RunFailure(std::string("cannot create: ") + std::strerror(errno), tmp);
  bool ok = ::fchmod(fd, mode) == 0;  // the umask may have narrowed it; never widen past mode
  ok = ok && ::write(fd, text.data(), text.size()) == static_cast<ssize_t>(text.size());
  ok = ok && ::fsync(fd) == 0;
  ok = (::close(fd) == 0) && ok;
  if (!ok || ::rename(tmp.c_str(), path.c_str()) != 0) {
    const std::string why = std::strerror(errno);
    ::unlink(tmp.c_str());
    throw RunFailure("cannot write: " + why, path.string());
  }
}

std::string read_key_file(const fs::path& path) {
  std::string text = read_file(path, 1024);
  while (!text.empty() && (text.back() == '\n' || text.back() == '\r' || text.back() == ' '))
    text.pop_back();
  if (!is_z85_key(text))
    throw InputError("not a CurveZMQ key (one line of 40 Z85 characters)", path.string());
  return text;
}

}  // namespace

void write_key_pair(const fs::path& dir, const std::string& name, const CurveKeyPair& pair) {
  if (!is_z85_key(pair.public_key) || !is_z85_key(pair.secret_key))
    throw InputError("key pair of '" + printable(name) + "' is not Z85");
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) throw RunFailure("cannot create key directory: " + ec.message(), dir.string());
  write_private_file(dir / (name + ".secret"), pair.secret_key + "\n", 0600);
  write_private_file(dir / (name + ".key"), pair.public_key + "\n", 0644);
}

std::string read_public_key(const fs::path& dir, const std::string& name) {
  return read_key_file(dir / (name + ".key"));
}

CurveKeyPair read_key_pair(const fs::path& dir, const std::string& name) {
  const fs::path secret = dir / (name + ".secret");
  struct stat st {};
  if (::stat(secret.c_str(), &st) == 0 && (st.st_mode & 077) != 0)
    throw InputError("secret key file is readable by group or others (chmod 600 it)",
                     secret.string());
  CurveKeyPair pair{read_public_key(dir, name), read_key_file(secret)};
  if (curve_public_key(pair.secret_key) != pair.public_key)
    throw InputError("public key does not belong to the secret key beside it",
                     (dir / (name + ".key")).string());
  return pair;
}

// ---------------------------------------------------------------------------------------------
// Transport

void ZmqTransportOptions::validate() const {
  if (bind.empty()) throw InputError("transport bind endpoint must not be empty");
  if (max_message_bytes < 1) throw InputError("max_message_bytes must be >= 1");
  if (send_queue < 1)
    throw InputError("send_queue must be >= 1, got " + std::to_string(send_queue));
  if (receive_queue < 1)
    throw InputError("receive_queue must be >= 1, got " + std::to_string(receive_queue));
  if (reconnect_interval_ms < 1) throw InputError("reconnect_interval_ms must be >= 1");
  if (curve) {
    if (!is_z85_key(own_key.public_key) || !is_z85_key(own_key.secret_key))
      throw InputError("curve transport needs its own Z85 key pair");
    for (const std::string& k : allowed_keys)
      if (!is_z85_key(k)) throw InputError("allowed key '" + printable(k) + "' is not Z85");
  }
}

struct ZmqTransport::State {
  zmq::context_t context{1};
  zmq::socket_t pull;
  std::map<std::string, zmq::socket_t, std::less<>> push;  // by destination endpoint
  std::thread zap;
  std::atomic<std::uint64_t> refused{0};
};

namespace {

constexpr std::int64_t kCurveOverhead = 1024;

// The ZAP handler (RFC 27): one request per handshake, frames
//   version "1.0", request id, domain, address, identity, mechanism, credentials...
// answered with version, request id, status code, status text, user id, metadata.
void serve_zap(zmq::context_t& context, std::set<std::string> allowed,
               std::atomic<std::uint64_t>& refused, std::promise<void>& bound) {
  zmq::socket_t handler(context, zmq::socket_type::rep);
  handler.set(zmq::sockopt::linger, 0);
  try {
    handler.bind("inproc://zeromq.zap.01");
  } catch (...) {
    bound.set_exception(std::current_exception());
    return;
  }
  bound.set_value();
  try {
    for (;;) {
      std::vector<zmq::message_t> frames;
      if (!zmq::recv_multipart(handler, std::back_inserter(frames))) continue;
      const auto text = [&](std::size_t k) {
        return k < frames.size() ? frames[k].to_string() : std::string();
      };
      std::string user;
      bool ok = false;
      if (frames.size() >= 7 && text(0) == "1.0" && text(5) == "CURVE" && frames[6].size() == 32) {
        std::array<char, 41> z85{};
        zmq_z85_encode(z85.data(), static_cast<const std::uint8_t*>(frames[6].data()), 32);
        user.assign(z85.data(), 40);
        ok = allowed.contains(user);
      }
      if (!ok) {
        refused.fetch_add(1, std::memory_order_relaxed);
        user.clear();
      }
      std::array<zmq::const_buffer, 6> reply = {
          zmq::str_buffer("1.0"),
          zmq::buffer(frames.size() > 1 ? frames[1].to_string_view() : std::string_view()),
          ok ? zmq::str_buffer("200") : zmq::str_buffer("400"),
          ok ? zmq::str_buffer("OK") : zmq::str_buffer("unknown key"),
          zmq::buffer(user),
          zmq::const_buffer()};
      zmq::send_multipart(handler, reply);
    }
  } catch (const zmq::error_t&) {
    // ETERM: the context is shutting down (the transport's destructor).
  }
}

}  // namespace

ZmqTransport::ZmqTransport(ZmqTransportOptions options)
    : options_(std::move(options)), state_(std::make_unique<State>()) {
  options_.validate();
  State& s = *state_;
  if (options_.curve) {
    // The handler must be bound before the server socket accepts its first handshake.
    std::promise<void> bound;
    std::future<void> ready = bound.get_future();
    s.zap = std::thread([&s, allowed = options_.allowed_keys, &bound] {
      serve_zap(s.context, allowed, s.refused, bound);
    });
    try {
      ready.get();
    } catch (const std::exception& e) {
      s.context.shutdown();
      s.zap.join();
      throw RunFailure(std::string("cannot start the ZAP handler: ") + e.what());
    }
  }
  try {
    s.pull = zmq::socket_t(s.context, zmq::socket_type::pull);
    s.pull.set(zmq::sockopt::linger, 0);
    s.pull.set(zmq::sockopt::rcvhwm, options_.receive_queue);
    // libzmq checks the limit on every wire frame, the CurveZMQ handshake commands included
    // (HELLO is 200 bytes, INITIATE about 250 plus the metadata), and a message frame is
    // lengthened by its box (command name, nonce, MAC); hence the allowance. Frames between the
    // two limits are counted in poll().
    s.pull.set(zmq::sockopt::maxmsgsize,
               static_cast<std::int64_t>(options_.max_message_bytes) + kCurveOverhead);
    if (options_.curve) {
      s.pull.set(zmq::sockopt::curve_server, true);
      s.pull.set(zmq::sockopt::curve_secretkey, options_.own_key.secret_key);
      s.pull.set(zmq::sockopt::zap_domain, "perron");
    }
    s.pull.bind(options_.bind);
    endpoint_ = s.pull.get(zmq::sockopt::last_endpoint);
  } catch (const zmq::error_t& e) {
    s.pull.close();
    s.context.shutdown();
    if (s.zap.joinable()) s.zap.join();
    throw RunFailure("cannot bind " + printable(options_.bind) + ": " + e.what());
  }
}

ZmqTransport::~ZmqTransport() {
  State& s = *state_;
  for (auto& [endpoint, socket] : s.push) socket.close();
  s.pull.close();
  s.context.shutdown();  // wakes the ZAP thread with ETERM
  if (s.zap.joinable()) s.zap.join();
  s.context.close();
}

void ZmqTransport::add_peer(const std::string& endpoint, const std::string& server_public_key) {
  if (options_.curve && !is_z85_key(server_public_key))
    throw InputError("public key of peer " + printable(endpoint) + " is not Z85");
  State& s = *state_;
  remove_peer(endpoint);
  zmq::socket_t push(s.context, zmq::socket_type::push);
  push.set(zmq::sockopt::linger, 0);
  push.set(zmq::sockopt::sndhwm, options_.send_queue);
  push.set(zmq::sockopt::immediate, true);
  push.set(zmq::sockopt::reconnect_ivl, options_.reconnect_interval_ms);
  push.set(zmq::sockopt::reconnect_ivl_max, 10 * options_.reconnect_interval_ms);
  if (options_.curve) {
    push.set(zmq::sockopt::curve_serverkey, server_public_key);
    push.set(zmq::sockopt::curve_publickey, options_.own_key.public_key);
    push.set(zmq::sockopt::curve_secretkey, options_.own_key.secret_key);
  }
  try {
    push.connect(endpoint);
  } catch (const zmq::error_t& e) {
    throw InputError("cannot connect to " + printable(endpoint) + ": " + e.what());
  }
  s.push.emplace(endpoint, std::move(push));
}

void ZmqTransport::remove_peer(std::string_view endpoint) {
  const auto it = state_->push.find(endpoint);
  if (it == state_->push.end()) return;
  it->second.close();
  state_->push.erase(it);
}

bool ZmqTransport::send(std::string_view to, std::span<const std::uint8_t> bytes) {
  if (bytes.size() > options_.max_message_bytes) {
    ++counters_.oversized;
    return false;
  }
  const auto it = state_->push.find(to);
  if (it == state_->push.end()) {
    ++counters_.unknown_endpoint;
    return false;
  }
  // EAGAIN: the send queue is full, or (ZMQ_IMMEDIATE) the neighbour is not connected.
  if (!it->second.send(zmq::buffer(bytes.data(), bytes.size()), zmq::send_flags::dontwait)) {
    ++counters_.queue_full;
    return false;
  }
  ++counters_.sent;
  return true;
}

std::size_t ZmqTransport::poll(std::vector<ReceivedBytes>& out) {
  std::size_t count = 0;
  zmq::message_t message;
  while (state_->pull.recv(message, zmq::recv_flags::dontwait)) {
    if (message.more()) {
      // Multipart: not a datagram of ours. Drop every part.
      while (message.more() && state_->pull.recv(message, zmq::recv_flags::dontwait)) {
      }
      ++counters_.malformed;
      continue;
    }
    if (message.size() > options_.max_message_bytes) {
      ++counters_.oversized;
      continue;
    }
    ReceivedBytes r;
    if (options_.curve) {
      const char* user = zmq_msg_gets(message.handle(), "User-Id");
      if (!user) {  // cannot happen with the ZAP handler above; never accept unlabelled bytes
        ++counters_.malformed;
        continue;
      }
      r.peer = user;
    }
    const auto* data = static_cast<const std::uint8_t*>(message.data());
    r.bytes.assign(data, data + message.size());
    out.push_back(std::move(r));
    ++count;
  }
  counters_.received += count;
  return count;
}

bool ZmqTransport::wait(double seconds) {
  zmq::pollitem_t item{state_->pull.handle(), 0, ZMQ_POLLIN, 0};
  const auto ms = std::chrono::milliseconds(static_cast<long>(std::max(0.0, seconds) * 1e3));
  try {
    return zmq::poll(&item, 1, ms) > 0;
  } catch (const zmq::error_t& e) {
    if (e.num() == EINTR) return false;  // a signal (SIGTERM): the caller checks its stop flag
    throw;
  }
}

TransportCounters ZmqTransport::counters() const {
  TransportCounters c = counters_;
  c.unauthenticated = state_->refused.load(std::memory_order_relaxed);
  return c;
}

}  // namespace perron::runtime
