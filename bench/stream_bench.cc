// STREAM triad, a[i] = b[i] + s c[i], on arrays far larger than the caches (3 x 80 MB): the
// sustainable memory bandwidth the closed-loop right-hand side is compared with (kernels_bench
// reports the bytes one RHS pass must move). Counted as STREAM does: 24 bytes per element
// (write-allocate traffic not counted). Threads(2): each thread its own arrays, aggregate rate.
#include <benchmark/benchmark.h>

#include <cstddef>
#include <memory>

namespace {

constexpr std::size_t kElements = 10'000'000;  // 80 MB per array

void BM_StreamTriad(benchmark::State& state) {
  const auto n = static_cast<std::size_t>(state.range(0));
  std::unique_ptr<double[]> a(new double[n]), b(new double[n]), c(new double[n]);
  for (std::size_t i = 0; i < n; ++i) a[i] = 0.0, b[i] = 1.0, c[i] = 2.0;
  const double s = 3.0;
  for (auto _ : state) {
    double* __restrict pa = a.get();
    const double* __restrict pb = b.get();
    const double* __restrict pc = c.get();
    for (std::size_t i = 0; i < n; ++i) pa[i] = pb[i] + s * pc[i];
    benchmark::DoNotOptimize(pa);
    benchmark::ClobberMemory();
  }
  state.SetBytesProcessed(static_cast<std::int64_t>(state.iterations()) *
                          static_cast<std::int64_t>(3 * sizeof(double) * n));
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations()) *
                          static_cast<std::int64_t>(n));
}
BENCHMARK(BM_StreamTriad)
    ->Arg(kElements)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->Threads(1)
    ->Threads(2);

// Random gather of 32-byte records (the structured RHS's per-link access) from a 32 MB array,
// for comparison with the streaming rate: bytes counted are the 32 used per gather.
void BM_RandomGather32(benchmark::State& state) {
  const auto n = static_cast<std::size_t>(state.range(0));
  const std::size_t links = 5 * n;
  struct alignas(32) Rec {
    double a, b, c, d;
  };
  std::unique_ptr<Rec[]> rec(new Rec[n]);
  std::unique_ptr<std::int32_t[]> idx(new std::int32_t[links]);
  std::uint64_t z = 88172645463325252ULL;
  for (std::size_t i = 0; i < n; ++i) rec[i] = {1.0, 2.0, 3.0, 4.0};
  for (std::size_t k = 0; k < links; ++k) {
    z ^= z << 13, z ^= z >> 7, z ^= z << 17;
    idx[k] = static_cast<std::int32_t>(z % n);
  }
  for (auto _ : state) {
    double s0 = 0, s1 = 0, s2 = 0, s3 = 0;
    for (std::size_t k = 0; k < links; ++k) {
      const Rec& r = rec[static_cast<std::size_t>(idx[k])];
      s0 += r.a, s1 += r.b, s2 += r.c, s3 += r.d;
    }
    benchmark::DoNotOptimize(s0 + s1 + s2 + s3);
  }
  state.SetBytesProcessed(static_cast<std::int64_t>(state.iterations()) *
                          static_cast<std::int64_t>(links * (32 + 4)));
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations()) *
                          static_cast<std::int64_t>(links));
}
BENCHMARK(BM_RandomGather32)->Arg(100'000)->Arg(1'000'000)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
