#pragma once
// An OpenMP parallel region entered only when it pays. `#pragma omp parallel if (false)` still
// makes a one-thread team, and libgomp then issues a futex wake at every barrier of the
// region's worksharing loops (~7 system calls per right-hand side): on a small fleet that is
// most of a simulation's time (45 000 futex calls in the paper's 80 s case). Outside a
// parallel region the `omp for` loops in `body` are orphaned and run serially with no team and
// no barrier, in the same order, so results are identical.
#include <utility>

namespace perron::detail {

template <class Body>
void omp_region([[maybe_unused]] bool parallel, [[maybe_unused]] int threads, Body&& body) {
#ifdef _OPENMP
  if (parallel) {
    if (threads > 0) {
#pragma omp parallel num_threads(threads)
      body();
    } else {
#pragma omp parallel
      body();
    }
    return;
  }
#endif
  std::forward<Body>(body)();
}

}  // namespace perron::detail
