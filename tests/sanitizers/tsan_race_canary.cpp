// A deliberate data race in an OpenMP loop: scripts/sanitizers.sh (tsan stage) checks that
// ThreadSanitizer with libomp's Archer tool reports it, so that a clean run of the kernels' tests
// means something (and that the race-free loop beside it is not reported).
#include <cstdio>
#include <cstdlib>

int main(int argc, char**) {
  const bool race = argc > 1;
  double a[1000], b[1000], sum = 0;
  for (int i = 0; i < 1000; ++i) a[i] = i;
#pragma omp parallel for schedule(static)
  for (int i = 0; i < 1000; ++i) b[i] = 2 * a[i];  // no race
  if (race) {
#pragma omp parallel for schedule(static)
    for (int i = 0; i < 1000; ++i) sum += b[i];  // the race
  }
  std::printf("%g %g\n", b[999], sum);
  return EXIT_SUCCESS;
}
