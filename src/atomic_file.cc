#include "perron/atomic_file.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <string>
#include <system_error>

#include "perron/error.hpp"

namespace perron {

namespace {

std::string errno_text(int err) { return std::generic_category().message(err); }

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

// Best effort: makes the rename itself durable. Failure here does not make the new contents
// wrong (they are already in place), so it is not reported.
void sync_directory(const std::filesystem::path& dir) {
  const int fd = ::open(dir.empty() ? "." : dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return;
  ::fsync(fd);
  ::close(fd);
}

}  // namespace

void write_file_atomic(const std::filesystem::path& path, std::string_view contents) {
  // Same directory as the destination: rename() is only atomic within one filesystem.
  std::filesystem::path tmp = path;
  tmp += ".tmp-" + std::to_string(::getpid());
  const std::string where = path.string();

  auto fail = [&](const std::string& what, int err) {
    std::error_code ignored;
    std::filesystem::remove(tmp, ignored);
    throw InputError(what + ": " + errno_text(err), where);
  };

  FileDescriptor fd(::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0666));
  if (fd.get() < 0) {
    // Nothing was created, so there is nothing to remove; say which file could not be made.
    throw InputError("cannot create temporary file '" + tmp.string() + "': " + errno_text(errno),
                     where);
  }
  // Replacing a file should not silently change its permissions (e.g. a group-readable report).
  struct stat old_stat;
  if (::stat(path.c_str(), &old_stat) == 0 && S_ISREG(old_stat.st_mode)) {
    ::fchmod(fd.get(), old_stat.st_mode & 07777);
  }
  if (const int err = write_all(fd.get(), contents)) fail("cannot write", err);
  // fsync before rename: otherwise a crash can leave the new name pointing at an empty file.
  if (::fsync(fd.get()) != 0) fail("cannot flush", errno);
  if (const int err = fd.close()) fail("cannot close", err);

  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) {
    std::error_code ignored;
    std::filesystem::remove(tmp, ignored);
    throw InputError("cannot rename temporary file into place: " + ec.message(), where);
  }
  sync_directory(path.parent_path());
}

std::string read_file(const std::filesystem::path& path) {
  const std::string where = path.string();
  FileDescriptor fd(::open(path.c_str(), O_RDONLY | O_CLOEXEC));
  if (fd.get() < 0) throw InputError("cannot open: " + errno_text(errno), where);
  struct stat st;
  if (::fstat(fd.get(), &st) != 0) throw InputError("cannot stat: " + errno_text(errno), where);
  if (S_ISDIR(st.st_mode)) throw InputError("is a directory, not a file", where);

  // One allocation of the reported size, filled in place; then keep reading into a small buffer
  // until EOF, because pipes and /proc files report size 0 and a file may grow while read.
  std::string out;
  out.resize(S_ISREG(st.st_mode) ? static_cast<std::size_t>(st.st_size) : 0);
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
  while (const std::size_t n = read_some(buffer, sizeof buffer)) out.append(buffer, n);
  return out;
}

}  // namespace perron
