#pragma once
// The process-running fixture of the CLI tests: a temporary directory per test, files written
// into it, the CLI (PERRON_CLI) run with stdout and stderr captured, and the one-line error
// contract checked.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>

#include "perron/atomic_file.hpp"
#include "test_paths.hpp"

namespace perron::testing {

struct CliRun {
  int code = -1;
  std::string out, err;
};

class CliFixture : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = std::filesystem::temp_directory_path() /
           ("perron-" + std::string(info->test_suite_name()) + "-" + std::to_string(::getpid()) +
            "-" + info->name());
    std::filesystem::remove_all(dir_);
    std::filesystem::create_directories(dir_);
  }
  void TearDown() override { std::filesystem::remove_all(dir_); }

  std::string file(const std::string& name, const std::string& contents) {
    const std::filesystem::path p = dir_ / name;
    std::ofstream(p, std::ios::binary) << contents;
    return p.string();
  }

  // Runs a shell command with stdout and stderr captured.
  CliRun run(const std::string& command) {
    const std::string out = (dir_ / "stdout.txt").string(), err = (dir_ / "stderr.txt").string();
    const std::string cmd = command + " >" + out + " 2>" + err;
    const int status = std::system(cmd.c_str());
    CliRun r;
    r.code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
    r.out = perron::read_file(out);
    r.err = perron::read_file(err);
    return r;
  }
  CliRun perron(const std::string& args) { return run(std::string(PERRON_CLI) + " " + args); }

  // Exit `code` and exactly one line "perron: error: <prefix>..." containing `fragment`.
  static void expect_one_line(const CliRun& r, int code, const std::string& prefix,
                              const std::string& fragment = "") {
    EXPECT_EQ(r.code, code) << r.err;
    EXPECT_EQ(r.err.rfind("perron: error: " + prefix, 0), 0u) << r.err;
    EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
    EXPECT_NE(r.err.find(fragment), std::string::npos) << r.err;
  }
  // Bad input: exit 2, one line.
  static void expect_input_error(const CliRun& r, const std::string& prefix,
                                 const std::string& fragment = "") {
    expect_one_line(r, 2, prefix, fragment);
  }

  std::filesystem::path dir_;
};

}  // namespace perron::testing
