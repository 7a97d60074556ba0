#include "test_paths.hpp"

// PERRON_TEST_SOURCE_DIR, PERRON_TEST_CLI and PERRON_TEST_CMAKE are set for this file only
// (tests/CMakeLists.txt).
namespace perron::test_paths {
const char* source_dir() { return PERRON_TEST_SOURCE_DIR; }
const char* cli() { return PERRON_TEST_CLI; }
const char* cmake_command() { return PERRON_TEST_CMAKE; }
}  // namespace perron::test_paths
