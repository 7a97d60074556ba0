#include "perron/atomic_file.hpp"

#include <fcntl.h>
#include <limits.h>
#include <pthread.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <csignal>
#include <cstring>
#include <mutex>
#include <new>
#include <optional>
#include <set>
#include <stdexcept>
#include <string>
#include <system_error>
#include <vector>

#include "perron/error.hpp"

namespace perron {

namespace {

namespace fs = std::filesystem;

std::string errno_text(int err) { return std::generic_category().message(err); }

// ---------------------------------------------------------------------------------------------
// Temporaries in flight, for the signal handler. A fixed array (no allocation, no locks) so that
// the handler may walk it: a slot is claimed with a compare-exchange 0 -> 1, its path copied, and
// then published with state 2; the handler unlinks the paths of slots in state 2. Paths are
// absolute, so that a chdir() between creation and the signal does not matter.

struct TemporarySlot {
  std::atomic<int> state{0};  // 0 free, 1 being filled, 2 live
  char path[PATH_MAX];
};
static_assert(std::atomic<int>::is_always_lock_free, "the signal handler reads these atomics");
TemporarySlot g_temporaries[kMaxTemporariesInFlight];

constexpr int kCleanupSignals[] = {SIGINT, SIGTERM, SIGHUP};

// Commits (renames of a set) running now. The committing thread blocks the cleanup signals,
// but a process-directed signal may land in another thread: its handler then waits (bounded,
// 5 s) for the commit to finish, so that the set is not left half-renamed by the process dying.
std::atomic<int> g_commits_in_progress{0};

extern "C" void remove_temporaries_and_reraise(int sig) {
  for (int i = 0; i < 500 && g_commits_in_progress.load() > 0; ++i) {
    struct timespec ten_ms = {0, 10 * 1000 * 1000};
    ::nanosleep(&ten_ms, nullptr);
  }
  remove_temporaries_in_flight();
  // Die exactly as the default disposition would: the signal is blocked while this handler runs,
  // so the re-raised one is delivered, with the default action, when the handler returns.
  struct sigaction dfl {};
  dfl.sa_handler = SIG_DFL;
  sigemptyset(&dfl.sa_mask);
  ::sigaction(sig, &dfl, nullptr);
  ::raise(sig);
}

// Installs the handler for each cleanup signal whose disposition is still SIG_DFL.
void install_cleanup_handlers() {
  static std::once_flag once;
  std::call_once(once, [] {
    for (const int sig : kCleanupSignals) {
      struct sigaction old {};
      if (::sigaction(sig, nullptr, &old) != 0) continue;
      if ((old.sa_flags & SA_SIGINFO) || old.sa_handler != SIG_DFL) continue;
      struct sigaction act {};
      act.sa_handler = remove_temporaries_and_reraise;
      sigfillset(&act.sa_mask);  // no other cleanup signal interrupts the cleanup
      ::sigaction(sig, &act, nullptr);
    }
  });
}

// Registers `tmp` for removal on a signal; returns the slot or -1 when none is free (or the path
// is too long), in which case the file is still written but not cleaned up by a signal.
int register_temporary(const fs::path& tmp) {
  install_cleanup_handlers();
  std::error_code ec;
  const fs::path absolute = fs::absolute(tmp, ec);
  const std::string& text = ec ? tmp.native() : absolute.native();
  if (text.size() >= PATH_MAX) return -1;
  for (std::size_t i = 0; i < kMaxTemporariesInFlight; ++i) {
    int expected = 0;
    if (!g_temporaries[i].state.compare_exchange_strong(expected, 1)) continue;
    std::memcpy(g_temporaries[i].path, text.c_str(), text.size() + 1);
    g_temporaries[i].state.store(2, std::memory_order_release);
    return static_cast<int>(i);
  }
  return -1;
}

void unregister_temporary(int slot) {
  if (slot >= 0) g_temporaries[slot].state.store(0, std::memory_order_release);
}

// Blocks the cleanup signals for the lifetime of the object (this thread), so that a commit of
// several renames is not cut in half; a signal that arrives meanwhile is delivered afterwards.
class CleanupSignalsBlocked {
 public:
  CleanupSignalsBlocked() {
    sigset_t set;
    sigemptyset(&set);
    for (const int sig : kCleanupSignals) sigaddset(&set, sig);
    ::pthread_sigmask(SIG_BLOCK, &set, &saved_);
  }
  ~CleanupSignalsBlocked() { ::pthread_sigmask(SIG_SETMASK, &saved_, nullptr); }
  CleanupSignalsBlocked(const CleanupSignalsBlocked&) = delete;
  CleanupSignalsBlocked& operator=(const CleanupSignalsBlocked&) = delete;

 private:
  sigset_t saved_;
};

// ---------------------------------------------------------------------------------------------

// Closes the descriptor on every exit path, so that an exception never leaks it.
class FileDescriptor {
 public:
  explicit FileDescriptor(int fd) : fd_(fd) {}
  FileDescriptor(const FileDescriptor&) = delete;
  FileDescriptor& operator=(const FileDescriptor&) = delete;
  ~FileDescriptor() {
    if (fd_ >= 0) ::close(fd_);
  }
  int get() const { return fd_; }
  // Closes now and reports the error: on NFS and some FUSE filesystems a failed write only
  // shows up at close().
  int close() {
    const int rc = ::close(fd_);
    fd_ = -1;
    return rc == 0 ? 0 : errno;
  }

 private:
  int fd_;
};

// Writes everything, retrying short writes and EINTR. Returns 0 or an errno value.
int write_all(int fd, std::string_view data) {
  while (!data.empty()) {
    const ssize_t n = ::write(fd, data.data(), data.size());
    if (n < 0) {
      if (errno == EINTR) continue;
      return errno;
    }
    data.remove_prefix(static_cast<std::size_t>(n));
  }
  return 0;
}

// Best effort: makes the renames themselves durable. Failure here does not make the new
// contents wrong (they are already in place), so it is not reported.
void sync_directory(const fs::path& dir) {
  const int fd = ::open(dir.empty() ? "." : dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return;
  ::fsync(fd);
  ::close(fd);
}

fs::path with_suffix(const fs::path& path, const char* what) {
  fs::path p = path;
  p += std::string(what) + std::to_string(::getpid());
  return p;
}

// One destination of a commit: its temporary (registered for signal cleanup while it exists)
// and the backup of the file it replaces.
struct Staged {
  fs::path dest, tmp, backup;
  int slot = -1;
  bool tmp_exists = false;
  bool has_backup = false;
};

// Removes what is left of a commit that did not finish: temporaries and backups (the restore
// of replaced files is done before, by the commit itself).
class StagedSet {
 public:
  explicit StagedSet(std::size_t n) : files_(n) {}
  ~StagedSet() { cleanup(); }
  // Idempotent; after a successful commit only the backups are left to remove.
  void cleanup() {
    for (Staged& s : files_) {
      if (s.tmp_exists) ::unlink(s.tmp.c_str());
      if (s.has_backup) ::unlink(s.backup.c_str());
      s.tmp_exists = s.has_backup = false;
      unregister_temporary(s.slot);
      s.slot = -1;
    }
  }
  StagedSet(const StagedSet&) = delete;
  StagedSet& operator=(const StagedSet&) = delete;
  Staged& operator[](std::size_t i) { return files_[i]; }
  std::size_t size() const { return files_.size(); }

 private:
  std::vector<Staged> files_;
};

// Writes and flushes the temporary of `s`. Throws RunFailure(dest).
void write_temporary(Staged& s, std::string_view contents) {
  const std::string where = s.dest.string();
  // Registered before it exists, so that no signal can fall between creation and registration
  // (unlinking a name that does not exist yet is harmless).
  s.slot = register_temporary(s.tmp);
  FileDescriptor fd(::open(s.tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0666));
  if (fd.get() < 0) {
    // Nothing was created (or something not ours is in the way): leave it, say which file.
    const int err = errno;
    unregister_temporary(s.slot);
    s.slot = -1;
    throw RunFailure("cannot create temporary file '" + s.tmp.string() + "': " + errno_text(err),
                     where);
  }
  s.tmp_exists = true;
  // Replacing a file should not silently change its permissions (e.g. a group-readable report).
  struct stat old_stat;
  if (::stat(s.dest.c_str(), &old_stat) == 0 && S_ISREG(old_stat.st_mode)) {
    ::fchmod(fd.get(), old_stat.st_mode & 07777);
  }
  if (const int err = write_all(fd.get(), contents))
    throw RunFailure("cannot write: " + errno_text(err), where);
  // fsync before rename: otherwise a crash can leave the new name pointing at an empty file.
  if (::fsync(fd.get()) != 0) throw RunFailure("cannot flush: " + errno_text(errno), where);
  if (const int err = fd.close()) throw RunFailure("cannot close: " + errno_text(err), where);
}

// Renames every temporary over its destination; on a failure puts back what was replaced and
// returns the error (the caller removes the leftovers).
std::optional<RunFailure> commit(StagedSet& staged, bool is_set) {
  // Backups first, so that a failure to make one still leaves every destination untouched. A
  // hard link costs no copy and rename(backup, dest) puts the old file back atomically. A
  // directory in the way gets none: the rename onto it fails below, and it is left alone.
  for (std::size_t i = 0; i < staged.size(); ++i) {
    Staged& s = staged[i];
    struct stat st;
    if (::lstat(s.dest.c_str(), &st) != 0 || S_ISDIR(st.st_mode)) continue;
    ::unlink(s.backup.c_str());  // a stale one of an earlier process with the same pid
    if (::link(s.dest.c_str(), s.backup.c_str()) != 0) {
      return RunFailure("cannot keep the previous file while replacing it ('" + s.backup.string() +
                            "'): " + errno_text(errno),
                        s.dest.string());
    }
    s.has_backup = true;
  }
  for (std::size_t i = 0; i < staged.size(); ++i) {
    Staged& s = staged[i];
    if (::rename(s.tmp.c_str(), s.dest.c_str()) == 0) {
      s.tmp_exists = false;
      continue;
    }
    const int err = errno;
    // Put back what was already replaced: all old, never a mix.
    std::string unrestored;
    for (std::size_t j = 0; j < i; ++j) {
      Staged& r = staged[j];
      const int rc =
          r.has_backup ? ::rename(r.backup.c_str(), r.dest.c_str()) : ::unlink(r.dest.c_str());
      if (rc == 0) {
        r.has_backup = false;
      } else if (r.has_backup) {
        // Keep the backup: it is the only copy of the previous contents.
        unrestored += (unrestored.empty() ? "" : ", ") + r.dest.string() + " (kept as " +
                      r.backup.string() + ")";
        r.has_backup = false;
      } else {
        unrestored += (unrestored.empty() ? "" : ", ") + r.dest.string();
      }
    }
    std::string message = "cannot rename the temporary file into place: " + errno_text(err);
    if (is_set) {
      message += unrestored.empty() ? "; the other files of the set were left as they were"
                                    : "; could not restore the previous " + unrestored;
    }
    return RunFailure(message, s.dest.string());
  }
  return std::nullopt;
}

}  // namespace

void remove_temporaries_in_flight() noexcept {
  for (TemporarySlot& slot : g_temporaries) {
    if (slot.state.load(std::memory_order_acquire) == 2) ::unlink(slot.path);
  }
}

void write_files_atomic(std::span<const OutputFile> files) {
  {
    std::set<fs::path> seen;
    for (const OutputFile& f : files) {
      if (!seen.insert(f.path.lexically_normal()).second)
        throw std::invalid_argument("write_files_atomic: '" + f.path.string() + "' given twice");
    }
  }
  StagedSet staged(files.size());
  for (std::size_t i = 0; i < files.size(); ++i) {
    // Same directory as the destination: rename() is only atomic within one filesystem.
    staged[i].dest = files[i].path;
    staged[i].tmp = with_suffix(files[i].path, ".tmp-");
    staged[i].backup = with_suffix(files[i].path, ".old-");
  }
  // Phase 1: every temporary written and flushed; a failure here changes no destination.
  for (std::size_t i = 0; i < files.size(); ++i) write_temporary(staged[i], files[i].contents);

  // Phase 2: the commit, with the cleanup signals blocked in this thread and the handler (should
  // another thread receive one) waiting for it; what is left over is removed before the signals
  // are let through.
  std::optional<RunFailure> failure;
  {
    const CleanupSignalsBlocked blocked;
    g_commits_in_progress.fetch_add(1);
    failure = commit(staged, files.size() > 1);
    staged.cleanup();
    g_commits_in_progress.fetch_sub(1);
  }
  if (failure) throw *failure;
  std::set<fs::path> dirs;
  for (std::size_t i = 0; i < staged.size(); ++i) dirs.insert(staged[i].dest.parent_path());
  for (const fs::path& dir : dirs) sync_directory(dir);
}

void write_file_atomic(const fs::path& path, std::string_view contents) {
  const OutputFile one[] = {{path, contents}};
  write_files_atomic(one);
}

std::string read_file(const fs::path& path, std::size_t max_bytes) {
  const std::string where = path.string();
  FileDescriptor fd(::open(path.c_str(), O_RDONLY | O_CLOEXEC));
  if (fd.get() < 0) throw InputError("cannot open: " + errno_text(errno), where);
  struct stat st;
  if (::fstat(fd.get(), &st) != 0) throw InputError("cannot stat: " + errno_text(errno), where);
  if (S_ISDIR(st.st_mode)) throw InputError("is a directory, not a file", where);
  // Devices and sockets never end (/dev/zero, /dev/urandom) or are not files at all; pipes are
  // kept (process substitution, `<(zcat graph.csv.gz)`), read up to the limit.
  if (S_ISCHR(st.st_mode) || S_ISBLK(st.st_mode) || S_ISSOCK(st.st_mode)) {
    throw InputError(std::string("is a ") + (S_ISSOCK(st.st_mode) ? "socket" : "device") +
                         ", not a file or a pipe",
                     where);
  }
  const auto too_large = [&] {
    return InputError("larger than the input limit of " + std::to_string(max_bytes) + " bytes",
                      where);
  };
  const std::size_t reported = S_ISREG(st.st_mode) ? static_cast<std::size_t>(st.st_size) : 0;
  if (reported > max_bytes) throw too_large();

  std::string out;
  try {
    // One allocation of the reported size, filled in place; then keep reading into a small
    // buffer until EOF, because pipes and /proc files report size 0 and a file may grow while
    // read — up to max_bytes, so that nothing is read without limit.
    out.resize(reported);
    std::size_t used = 0;
    auto read_some = [&](char* dst, std::size_t cap) -> std::size_t {
      for (;;) {
        const ssize_t n = ::read(fd.get(), dst, cap);
        if (n >= 0) return static_cast<std::size_t>(n);
        if (errno != EINTR) throw InputError("cannot read: " + errno_text(errno), where);
      }
    };
    while (used < out.size()) {
      const std::size_t n = read_some(out.data() + used, out.size() - used);
      if (n == 0) break;  // the file shrank
      used += n;
    }
    out.resize(used);
    char buffer[65536];
    while (const std::size_t n = read_some(buffer, sizeof buffer)) {
      if (n > max_bytes - out.size()) throw too_large();
      out.append(buffer, n);
    }
  } catch (const std::bad_alloc&) {
    throw InputError("not enough memory to read the file", where);
  } catch (const std::length_error&) {
    throw InputError("not enough memory to read the file", where);
  }
  return out;
}

}  // namespace perron
