#pragma once
// Seeded rapidcheck properties for Google Test. RC_GTEST_PROP draws its seed at random unless
// RC_PARAMS is set, which breaks the suite's rule that every RNG is seeded; PERRON_RC_PROP runs
// the same kind of property with a fixed seed and number of cases, so a failure reproduces on
// every run (rapidcheck still shrinks it and prints the smallest counterexample).
#include <gtest/gtest.h>
#include <rapidcheck.h>

#include <cstdint>
#include <sstream>
#include <string>

namespace perron::testing {

template <typename Testable>
void check_property(Testable&& testable, std::uint64_t seed, int cases) {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  rc::detail::TestMetadata metadata;
  metadata.id = std::string(info->test_suite_name()) + "/" + info->name();
  metadata.description = info->name();
  rc::detail::TestParams params;
  params.seed = seed;
  params.maxSuccess = cases;
  const auto result = rc::detail::checkTestable(std::forward<Testable>(testable), metadata, params);
  if (!result.template is<rc::detail::SuccessResult>()) {
    std::ostringstream out;
    rc::detail::printResultMessage(result, out);
    FAIL() << out.str();
  }
}

}  // namespace perron::testing

// A Google Test that checks a rapidcheck property with `seed` over `cases` generated cases.
#define PERRON_RC_PROP(Suite, Name, Seed, Cases, ArgList)                             \
  void perron_rc_prop_##Suite##_##Name ArgList;                                       \
  TEST(Suite, Name) {                                                                 \
    ::perron::testing::check_property(&perron_rc_prop_##Suite##_##Name, Seed, Cases); \
  }                                                                                   \
  void perron_rc_prop_##Suite##_##Name ArgList
