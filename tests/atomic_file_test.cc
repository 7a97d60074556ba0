// write_file_atomic either replaces the destination completely or leaves it untouched, and
// never leaves its temporary file behind; read_file returns exact bytes.
#include "perron/atomic_file.hpp"

#include <gtest/gtest.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <csignal>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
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
    FAIL() << "expected InputError";
  } catch (const InputError& e) {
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
  EXPECT_THROW(write_file_atomic(p, "new"), InputError);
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
  EXPECT_THROW(write_file_atomic(p, "new"), InputError);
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
  } catch (const InputError& e) {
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

}  // namespace
}  // namespace perron
