// write_file_atomic either replaces the destination completely or leaves it untouched, and
// never leaves its temporary file behind, not even when the process is killed by SIGINT/SIGTERM
// mid-write; write_files_atomic replaces a set of files all or nothing; read_file returns exact
// bytes and never reads without limit. Failures of the environment are RunFailure, bad input
// paths InputError.
#include "perron/atomic_file.hpp"

#include <fcntl.h>
#include <gtest/gtest.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <csignal>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "perron/error.hpp"

namespace perron {
namespace {

namespace fs = std::filesystem;

class AtomicFile : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() /
           ("perron_atomic_" + std::to_string(::getpid()) + "_" + info->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  // Names of everything in dir_, to check that no temporary file is left over.
  std::vector<std::string> listing(const fs::path& dir) const {
    std::vector<std::string> names;
    for (const auto& entry : fs::directory_iterator(dir)) names.push_back(entry.path().filename());
    std::sort(names.begin(), names.end());
    return names;
  }

  fs::path temp_name(const fs::path& dest) const {
    fs::path t = dest;
    t += ".tmp-" + std::to_string(::getpid());
    return t;
  }

  fs::path dir_;
};

std::string random_bytes(std::size_t size, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::string s(size, '\0');
  for (char& c : s) c = static_cast<char>(rng() & 0xFF);
  return s;
}

TEST_F(AtomicFile, WritesContentsAndLeavesNoTemporary) {
  const fs::path p = dir_ / "out.csv";
  const std::string contents = random_bytes(100000, 1);  // includes NUL bytes
  write_file_atomic(p, contents);
  EXPECT_EQ(read_file(p), contents);
  EXPECT_EQ(listing(dir_), std::vector<std::string>{"out.csv"});
}

TEST_F(AtomicFile, ReplacesExistingFileAndKeepsItsPermissions) {
  const fs::path p = dir_ / "out.csv";
  write_file_atomic(p, "old contents that are longer than the new ones\n");
  ASSERT_EQ(::chmod(p.c_str(), 0640), 0);
  write_file_atomic(p, "new\n");
  EXPECT_EQ(read_file(p), "new\n");
  struct stat st;
  ASSERT_EQ(::stat(p.c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0640u);
  EXPECT_EQ(listing(dir_), std::vector<std::string>{"out.csv"});
}

TEST_F(AtomicFile, EmptyContents) {
  const fs::path p = dir_ / "empty";
  write_file_atomic(p, "");
  EXPECT_TRUE(fs::exists(p));
  EXPECT_EQ(read_file(p), "");
}

TEST_F(AtomicFile, MissingDirectoryThrowsAndCreatesNothing) {
  const fs::path p = dir_ / "no" / "such" / "dir" / "out.csv";
  try {
    write_file_atomic(p, "x");
    FAIL() << "expected RunFailure";
  } catch (const RunFailure& e) {
    EXPECT_EQ(e.file(), p.string());
    EXPECT_NE(e.located().find(p.string()), std::string::npos);
  }
  EXPECT_TRUE(listing(dir_).empty());
}

TEST_F(AtomicFile, FailedRenameKeepsDestinationAndRemovesTemporary) {
  // A non-empty directory cannot be replaced by a file: the rename fails after the temporary
  // has been fully written.
  const fs::path p = dir_ / "out";
  fs::create_directories(p);
  { std::ofstream(p / "inside") << "keep"; }
  EXPECT_THROW(write_file_atomic(p, "new"), RunFailure);
  EXPECT_FALSE(fs::exists(temp_name(p)));
  EXPECT_TRUE(fs::is_directory(p));
  EXPECT_EQ(read_file(p / "inside"), "keep");
  EXPECT_EQ(listing(dir_), std::vector<std::string>{"out"});
}

TEST_F(AtomicFile, UncreatableTemporaryKeepsDestination) {
  const fs::path p = dir_ / "out.csv";
  write_file_atomic(p, "old");
  // Something that is not a file already sits where the temporary would go.
  fs::create_directories(temp_name(p) / "blocker");
  EXPECT_THROW(write_file_atomic(p, "new"), RunFailure);
  EXPECT_EQ(read_file(p), "old");
  EXPECT_TRUE(fs::exists(temp_name(p) / "blocker"));  // not ours: left alone
}

TEST_F(AtomicFile, FailedWriteKeepsDestinationAndRemovesTemporary) {
  // Make write() itself fail part-way: with a file-size limit (and SIGXFSZ ignored) the kernel
  // returns EFBIG. Root ignores permission bits, so this is the portable way to test it.
  const fs::path p = dir_ / "out.csv";
  write_file_atomic(p, "old");
  struct rlimit saved;
  ASSERT_EQ(::getrlimit(RLIMIT_FSIZE, &saved), 0);
  const auto old_handler = std::signal(SIGXFSZ, SIG_IGN);
  struct rlimit small = saved;
  small.rlim_cur = 4096;
  ASSERT_EQ(::setrlimit(RLIMIT_FSIZE, &small), 0);
  bool threw = false;
  try {
    write_file_atomic(p, std::string(100000, 'x'));
  } catch (const RunFailure& e) {
    threw = true;
    EXPECT_EQ(e.file(), p.string());
  }
  ::setrlimit(RLIMIT_FSIZE, &saved);
  std::signal(SIGXFSZ, old_handler);
  EXPECT_TRUE(threw);
  EXPECT_EQ(read_file(p), "old");
  EXPECT_EQ(listing(dir_), std::vector<std::string>{"out.csv"});
}

TEST_F(AtomicFile, RelativePathUsesCurrentDirectory) {
  const fs::path cwd = fs::current_path();
  fs::current_path(dir_);
  write_file_atomic("rel.txt", "r");
  fs::current_path(cwd);
  EXPECT_EQ(read_file(dir_ / "rel.txt"), "r");
}

TEST_F(AtomicFile, ReadFileErrorsNameThePath) {
  const fs::path missing = dir_ / "missing";
  try {
    read_file(missing);
    FAIL() << "expected InputError";
  } catch (const InputError& e) {
    EXPECT_EQ(e.file(), missing.string());
    EXPECT_EQ(e.line(), 0);
  }
  try {
    read_file(dir_);
    FAIL() << "expected InputError";
  } catch (const InputError& e) {
    EXPECT_EQ(e.file(), dir_.string());
  }
}

TEST_F(AtomicFile, ReadFileReadsFilesWithoutAKnownSize) {
  // /proc files report size 0; the contents must still be read.
  const std::string self = read_file("/proc/self/status");
  EXPECT_NE(self.find("Name:"), std::string::npos);
}

// --- Sets of files: all new or all old -------------------------------------------------------

TEST_F(AtomicFile, FileSetIsReplacedTogether) {
  const fs::path a = dir_ / "timeseries.csv", b = dir_ / "summary.json";
  const OutputFile first[] = {{a, "a1"}, {b, "b1"}};
  write_files_atomic(first);
  const OutputFile second[] = {{a, "a2"}, {b, "b2"}};
  write_files_atomic(second);
  EXPECT_EQ(read_file(a), "a2");
  EXPECT_EQ(read_file(b), "b2");
  EXPECT_EQ(listing(dir_), (std::vector<std::string>{"summary.json", "timeseries.csv"}));
}

TEST_F(AtomicFile, FailedRenameInASetRestoresTheFilesAlreadyReplaced) {
  // The second destination is a non-empty directory: its rename fails after the first file has
  // been replaced, so the first must get its previous contents back.
  const fs::path a = dir_ / "timeseries.csv", b = dir_ / "summary.json";
  write_file_atomic(a, "old timeseries");
  ASSERT_EQ(::chmod(a.c_str(), 0640), 0);
  fs::create_directories(b);
  { std::ofstream(b / "inside") << "keep"; }
  const OutputFile set[] = {{a, "new timeseries"}, {b, "new summary"}};
  try {
    write_files_atomic(set);
    FAIL() << "expected RunFailure";
  } catch (const RunFailure& e) {
    EXPECT_EQ(e.file(), b.string());
  }
  EXPECT_EQ(read_file(a), "old timeseries");
  struct stat st;
  ASSERT_EQ(::stat(a.c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0640u);
  EXPECT_EQ(read_file(b / "inside"), "keep");
  EXPECT_EQ(listing(dir_), (std::vector<std::string>{"summary.json", "timeseries.csv"}));
}

TEST_F(AtomicFile, FailedRenameInASetRemovesFilesThatDidNotExistBefore) {
  const fs::path a = dir_ / "a", b = dir_ / "b";
  fs::create_directories(b / "sub");
  const OutputFile set[] = {{a, "new a"}, {b, "new b"}};
  EXPECT_THROW(write_files_atomic(set), RunFailure);
  EXPECT_EQ(listing(dir_), std::vector<std::string>{"b"});  // "a" did not exist: still does not
}

TEST_F(AtomicFile, FailedWriteInASetTouchesNoDestination) {
  const fs::path a = dir_ / "a", b = dir_ / "missing-dir" / "b";
  write_file_atomic(a, "old a");
  const OutputFile set[] = {{a, "new a"}, {b, "new b"}};
  try {
    write_files_atomic(set);
    FAIL() << "expected RunFailure";
  } catch (const RunFailure& e) {
    EXPECT_EQ(e.file(), b.string());
  }
  EXPECT_EQ(read_file(a), "old a");
  EXPECT_EQ(listing(dir_), std::vector<std::string>{"a"});
}

TEST_F(AtomicFile, SameFileTwiceInASetIsAProgrammingError) {
  const OutputFile set[] = {{dir_ / "a", "1"}, {dir_ / "." / "a", "2"}};
  EXPECT_THROW(write_files_atomic(set), std::invalid_argument);
  EXPECT_TRUE(listing(dir_).empty());
}

// --- Signals ---------------------------------------------------------------------------------

// A child process writes a large file; the parent stops it while its temporary exists (so the
// rename has certainly not happened yet), sends `sig` and lets it run on. The child must die by
// that signal, with neither the destination nor the temporary left behind.
void expect_signal_removes_temporary(const fs::path& dir, int sig) {
  const fs::path dest = dir / "timeseries.csv";
  for (std::size_t size = std::size_t{16} << 20; size <= (std::size_t{256} << 20); size *= 2) {
    const pid_t child = ::fork();
    ASSERT_GE(child, 0);
    if (child == 0) {
      // No setup: the handler is the library's business (installed by the first write, here or
      // in the parent before the fork).
      try {
        write_file_atomic(dest, std::string(size, 'x'));
      } catch (...) {
        ::_exit(3);
      }
      ::_exit(0);
    }
    fs::path tmp = dest;
    tmp += ".tmp-" + std::to_string(child);
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    bool stopped_mid_write = false;
    while (std::chrono::steady_clock::now() < deadline) {
      if (fs::exists(tmp)) {
        ::kill(child, SIGSTOP);
        // Stopped with the temporary still present: the rename is still ahead of it.
        stopped_mid_write = fs::exists(tmp) && !fs::exists(dest);
        if (stopped_mid_write) ::kill(child, sig);
        ::kill(child, SIGCONT);
        break;
      }
      int status = 0;
      if (::waitpid(child, &status, WNOHANG) == child) break;  // finished before we looked
    }
    int status = 0;
    if (!stopped_mid_write) {
      ::kill(child, SIGKILL);
      ::waitpid(child, &status, 0);
      std::error_code ec;
      fs::remove(dest, ec);
      fs::remove(tmp, ec);
      continue;  // too fast to catch: try a larger write
    }
    ASSERT_EQ(::waitpid(child, &status, 0), child);
    EXPECT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == sig) << "status " << status;
    EXPECT_FALSE(fs::exists(tmp)) << tmp;
    EXPECT_FALSE(fs::exists(dest));
    std::vector<std::string> names;
    for (const auto& entry : fs::directory_iterator(dir)) names.push_back(entry.path().filename());
    EXPECT_TRUE(names.empty()) << names.front();
    return;
  }
  FAIL() << "could not catch the child in the middle of a write";
}

TEST_F(AtomicFile, SigtermDuringAWriteRemovesTheTemporary) {
  expect_signal_removes_temporary(dir_, SIGTERM);
}

TEST_F(AtomicFile, SigintDuringAWriteRemovesTheTemporary) {
  expect_signal_removes_temporary(dir_, SIGINT);
}

TEST_F(AtomicFile, AnApplicationHandlerIsLeftAlone) {
  // The library installs its handler only over the default disposition.
  const pid_t child = ::fork();
  ASSERT_GE(child, 0);
  if (child == 0) {
    std::signal(SIGHUP, SIG_IGN);
    write_file_atomic(dir_ / "x", "x");
    struct sigaction now {};
    ::sigaction(SIGHUP, nullptr, &now);
    ::_exit(now.sa_handler == SIG_IGN ? 0 : 1);
  }
  int status = 0;
  ASSERT_EQ(::waitpid(child, &status, 0), child);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << status;
}

// --- Reading without limit -------------------------------------------------------------------

TEST_F(AtomicFile, DevicesAreRefusedNotReadForever) {
  // /dev/zero never ends: before, it was read until memory ran out.
  for (const char* device : {"/dev/zero", "/dev/urandom", "/dev/null"}) {
    try {
      read_file(device);
      FAIL() << "expected InputError for " << device;
    } catch (const InputError& e) {
      EXPECT_EQ(e.file(), device);
      EXPECT_NE(std::string(e.what()).find("device"), std::string::npos) << e.what();
    }
  }
}

TEST_F(AtomicFile, PipesAreReadUpToTheLimit) {
  const fs::path fifo = dir_ / "fifo";
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0);
  const auto old_handler = std::signal(SIGPIPE, SIG_IGN);
  // An endless writer: the reader must stop at its limit, not at the end of the memory.
  std::thread writer([&] {
    const int fd = ::open(fifo.c_str(), O_WRONLY);
    if (fd < 0) return;
    const std::string chunk(65536, 'z');
    while (::write(fd, chunk.data(), chunk.size()) > 0) {
    }
    ::close(fd);
  });
  try {
    read_file(fifo, std::size_t{1} << 20);
    ADD_FAILURE() << "expected InputError";
  } catch (const InputError& e) {
    EXPECT_EQ(e.file(), fifo.string());
    EXPECT_NE(std::string(e.what()).find("limit of 1048576 bytes"), std::string::npos) << e.what();
  }
  writer.join();
  std::signal(SIGPIPE, old_handler);
}

TEST_F(AtomicFile, PipesWithinTheLimitAreReadWhole) {
  const fs::path fifo = dir_ / "fifo";
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0);
  const std::string contents = random_bytes(300000, 7);
  std::thread writer([&] {
    const int fd = ::open(fifo.c_str(), O_WRONLY);
    if (fd < 0) return;
    ::write(fd, contents.data(), contents.size());
    ::close(fd);
  });
  EXPECT_EQ(read_file(fifo), contents);
  writer.join();
}

TEST_F(AtomicFile, RegularFilesAboveTheLimitAreRefused) {
  const fs::path p = dir_ / "big";
  write_file_atomic(p, std::string(1000, 'a'));
  EXPECT_EQ(read_file(p, 1000).size(), 1000u);
  EXPECT_THROW(read_file(p, 999), InputError);
}

}  // namespace
}  // namespace perron
