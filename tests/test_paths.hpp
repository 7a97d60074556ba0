#pragma once
// Where the tests find the source tree, the CLI and CMake. The paths are compiled into one file
// (test_paths.cc) instead of being -D definitions of every test file: an absolute path in the
// compile line of every file would give each checkout its own compiler cache entries, and a
// fresh clone (CI) would recompile the whole suite.
namespace perron::test_paths {
const char* source_dir();     // the project's source tree
const char* cli();            // the perron executable of this build
const char* cmake_command();  // the cmake that configured this build
}  // namespace perron::test_paths

#define PERRON_SOURCE_DIR (::perron::test_paths::source_dir())
#ifdef PERRON_TEST_HAVE_CLI
#define PERRON_CLI (::perron::test_paths::cli())
#define PERRON_CMAKE_COMMAND (::perron::test_paths::cmake_command())
#endif
