// The canary of the AddressSanitizer + UndefinedBehaviorSanitizer stage (scripts/sanitizers.sh):
// built with the stage's flags, it must exit 0 without an argument and be stopped by the sanitizers
// with "heap" (a heap buffer overflow) or "ub" (a signed integer overflow), so that a stage whose
// flags stopped working is noticed.
#include <cstdio>
#include <cstring>
#include <limits>
#include <vector>

int main(int argc, char** argv) {
  std::vector<int> v(8, 1);
  volatile int n = static_cast<int>(v.size());
  int sum = 0;
  if (argc > 1 && std::strcmp(argv[1], "heap") == 0) n = n + 1;  // reads v[8]
  for (int i = 0; i < n; ++i) sum += v.data()[i];
  if (argc > 1 && std::strcmp(argv[1], "ub") == 0) {
    volatile int big = std::numeric_limits<int>::max();
    sum += big;  // signed overflow
  }
  std::printf("%d\n", sum);
  return 0;
}
