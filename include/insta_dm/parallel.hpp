// insta_dm/parallel.hpp: OpenMP, optional. Without OpenMP (or with INSTA_DM_NO_OPENMP defined) every
// loop runs serially and gives the same results.
#pragma once

#include <stdexcept>
#include <string>

#if defined(_OPENMP) && !defined(INSTA_DM_NO_OPENMP)
#include <omp.h>
#define INSTA_DM_HAS_OPENMP 1
#define INSTA_DM_PRAGMA(x) _Pragma(#x)
#define INSTA_DM_OMP(directive) INSTA_DM_PRAGMA(omp directive)
#else
#define INSTA_DM_HAS_OPENMP 0
#define INSTA_DM_OMP(directive)
#endif

// `#pragma omp simd` is a request: clang reports a loop it could not vectorise (at -O1, under the
// sanitizers, on another CPU) as the warning -Wpass-failed, an error under -Werror. The headers
// with simd loops put their code between these two, so that this one warning stays theirs.
#if defined(__clang__) && defined(__has_warning)
#if __has_warning("-Wpass-failed")
#define INSTA_DM_SIMD_WARNINGS_OFF \
  _Pragma("clang diagnostic push") _Pragma("clang diagnostic ignored \"-Wpass-failed\"")
#define INSTA_DM_SIMD_WARNINGS_ON _Pragma("clang diagnostic pop")
#endif
#endif
#ifndef INSTA_DM_SIMD_WARNINGS_OFF
#define INSTA_DM_SIMD_WARNINGS_OFF
#define INSTA_DM_SIMD_WARNINGS_ON
#endif

namespace insta_dm {

/// True when the pixel loops of this translation unit run under OpenMP.
constexpr bool has_openmp() { return INSTA_DM_HAS_OPENMP != 0; }

/// The number of threads the next parallel loop will use (1 without OpenMP).
inline int max_threads() {
#if INSTA_DM_HAS_OPENMP
  return omp_get_max_threads();
#else
  return 1;
#endif
}

/// The most threads set_num_threads accepts: 1024, or OpenMP's thread limit (OMP_THREAD_LIMIT) if
/// lower. (libgomp crashes creating 100000 threads instead of reporting an error.)
inline int max_num_threads() {
  constexpr int kMaxThreads = 1024;
#if INSTA_DM_HAS_OPENMP
  const int limit = omp_get_thread_limit();
  return limit >= 1 && limit < kMaxThreads ? limit : kMaxThreads;
#else
  return kMaxThreads;
#endif
}

/// Sets the number of threads for later loops (no effect without OpenMP). n in [1, max_num_threads()].
inline void set_num_threads(int n) {
  if (n < 1 || n > max_num_threads())
    throw std::invalid_argument("set_num_threads: argument 'n' must be in [1, " + std::to_string(max_num_threads()) +
                                "], got " + std::to_string(n));
#if INSTA_DM_HAS_OPENMP
  omp_set_num_threads(n);
#else
  (void)n;
#endif
}

namespace detail {
/// The calling thread's index in the current parallel team (0 outside one or without OpenMP).
inline int thread_index() {
#if INSTA_DM_HAS_OPENMP
  return omp_get_thread_num();
#else
  return 0;
#endif
}
}  // namespace detail

}  // namespace insta_dm
