// Google Benchmark of the integer search's hot path, one block per iteration (so the Time column
// is the time per block):
//   BM_CrossCorrelate  match::cross_correlate: the raw n x n template x (2s+1)^2 candidates kernel;
//   BM_CsmEvaluate     match::CsmSurface::evaluate: the whole CSM surface of one block (template
//                      statistics, area copy, box sums, the correlation, the CSM values);
//   BM_MatchGrid       match::match_grid on one thread: the shared-cell full search with the
//                      sub-pixel fit, a 256 x 256 pair, blocks on a grid of step n / 2 (Time is
//                      per grid; items_per_second counts blocks).
//   BM_MatchGridStep   the same against the grid step (issue 15's dense mode): block 16, search
//                      +-16, the two image-shift iterations (match()'s defaults), steps 16 .. 1;
//                      counter cpu_us_per_point (thread CPU time per block).
//   BM_MatchPropagate  match::match_propagate (strategy="propagate") on 1 and 2 threads: a 512 x 512 and a
//                      2048 x 2048 speckle pair (in cache / not) translated by (5.3, -2.7) px, block 32, step 16, search +-16,
//                      match()'s defaults (two image-shift steps, min_score 0.5); counter
//                      cpu_us_per_point.
// Arguments: block side n = 16/32/64, search half-width s = 8/16.
// Counters (over the wall-clock time of the timed loop; the cpu_ ones over its thread CPU time): GFLOP/s of the correlation (2 n^2 (2s+1)^2 useful flops per block: one multiply and
// one add per template pixel and candidate; the evaluate() row counts the same flops, so its
// figure is the correlation-equivalent rate) and peak_frac, that rate over one core's FMA peak:
//   peak = 1 core x clock (first "cpu MHz" of /proc/cpuinfo) x 2 FMA units x lanes x 2 flops,
//   lanes = 16 (AVX-512, if the CPU has avx512f), 8 (AVX2), else 4 (SSE).
// The assumption is printed on stderr and stored in the context (--benchmark_format=json).
#include <benchmark/benchmark.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <ctime>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include "optistrain/image_view.hpp"
#include "optistrain/match/correlate.hpp"
#include "optistrain/match/csm.hpp"
#include "optistrain/match/match_grid.hpp"
#include "optistrain/match/propagate.hpp"
#include "optistrain/match/settings.hpp"

namespace {

using optistrain::ImageView;
namespace match = optistrain::match;

struct Peak {
  double mhz = 0.0;
  int lanes = 8;
  const char* isa = "AVX2";
  double flops() const { return 1.0 * mhz * 1e6 * 2 * lanes * 2; }  // 1 core, 2 FMA units, 2 flops/FMA
};

double cpu_mhz() {
  std::ifstream in("/proc/cpuinfo");
  for (std::string line; std::getline(in, line);) {
    if (line.rfind("cpu MHz", 0) == 0) {
      const auto colon = line.find(':');
      if (colon != std::string::npos) return std::stod(line.substr(colon + 1));
    }
  }
  return 0.0;
}

Peak detect_peak() {
  Peak p;
  p.mhz = cpu_mhz();
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx512f")) {
    p.lanes = 16, p.isa = "AVX-512";
  } else if (__builtin_cpu_supports("avx2")) {
    p.lanes = 8, p.isa = "AVX2";
  } else {
    p.lanes = 4, p.isa = "SSE";
  }
  return p;
}

const Peak& peak() {
  static const Peak p = detect_peak();
  return p;
}

std::vector<float> random_floats(std::size_t count, unsigned seed, float lo, float hi) {
  std::mt19937 gen(seed);
  std::uniform_real_distribution<float> dist(lo, hi);
  std::vector<float> v(count);
  for (auto& x : v) x = dist(gen);
  return v;
}

double thread_cpu_seconds() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}

// Wall-clock and thread CPU seconds of the timed loop, measured here so that the counters are
// plain numbers (Google Benchmark's rate counters would print them with a "/s" suffix).
class LoopClock {
 public:
  LoopClock() : start_(std::chrono::steady_clock::now()), cpu_start_(thread_cpu_seconds()) {}
  double seconds() const { return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count(); }
  double cpu_seconds() const { return thread_cpu_seconds() - cpu_start_; }

 private:
  std::chrono::steady_clock::time_point start_;
  double cpu_start_;
};

// GFLOP/s and peak_frac over the wall-clock time; cpu_GFLOP/s and cpu_peak_frac over the
// thread's CPU time, which a loaded machine (another process on the core) does not inflate.
void set_counters(benchmark::State& state, const LoopClock& clock, int n, int candidates_per_side) {
  const double seconds = clock.seconds(), cpu = clock.cpu_seconds();
  const double flops = 2.0 * n * n * candidates_per_side * candidates_per_side * state.iterations();
  const double rate = seconds > 0 ? flops / seconds : 0.0, cpu_rate = cpu > 0 ? flops / cpu : 0.0;
  state.SetItemsProcessed(state.iterations());  // items = blocks
  state.counters["GFLOP/s"] = rate * 1e-9;
  state.counters["peak_frac"] = peak().mhz > 0 ? rate / peak().flops() : 0.0;
  state.counters["cpu_GFLOP/s"] = cpu_rate * 1e-9;
  state.counters["cpu_peak_frac"] = peak().mhz > 0 ? cpu_rate / peak().flops() : 0.0;
}

// The kernel alone: zero-mean-like template, a search area padded as the kernel requires.
void BM_CrossCorrelate(benchmark::State& state) {
  const int n = static_cast<int>(state.range(0)), s = static_cast<int>(state.range(1));
  const int count = 2 * s + 1;
  const int row_len = match::correlate_row_length(n, count);
  const int rows = n + count - 1;
  const auto tmpl = random_floats(static_cast<std::size_t>(n) * n, 1, -50.f, 50.f);
  std::vector<float> area(static_cast<std::size_t>(rows) * row_len, 0.0f);
  const auto values = random_floats(area.size(), 2, -50.f, 50.f);
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < n + count - 1; ++c) area[r * row_len + c] = values[r * row_len + c];
  std::vector<float> out(static_cast<std::size_t>(count) * count);
  const LoopClock clock;
  for (auto _ : state) {
    match::cross_correlate(tmpl.data(), n, area.data(), row_len, count, count, out.data());
    benchmark::DoNotOptimize(out.data());
    benchmark::ClobberMemory();
  }
  set_counters(state, clock, n, count);
}

// One block's whole CSM surface, in the middle of a 256 x 256 random image pair.
void BM_CsmEvaluate(benchmark::State& state) {
  const int n = static_cast<int>(state.range(0)), s = static_cast<int>(state.range(1));
  constexpr int kSide = 256;
  const auto ref_px = random_floats(kSide * kSide, 3, 0.f, 255.f);
  const auto cur_px = random_floats(kSide * kSide, 4, 0.f, 255.f);
  const ImageView ref(ref_px.data(), kSide, kSide), cur(cur_px.data(), kSide, kSide);
  const int x0 = (kSide - n) / 2, y0 = x0;
  const match::Window window{-s, s, -s, s};
  match::CsmSurface surface;
  const LoopClock clock;
  for (auto _ : state) {
    const auto status = surface.evaluate(ref, cur, x0, y0, n, window, 0.2, 0.0);
    benchmark::DoNotOptimize(status);
    benchmark::DoNotOptimize(surface.values().data());
  }
  set_counters(state, clock, n, 2 * s + 1);
}

// The shared-cell full search over a whole grid, one thread; reported per block.
void BM_MatchGrid(benchmark::State& state) {
  const int n = static_cast<int>(state.range(0)), s = static_cast<int>(state.range(1));
  constexpr int kSide = 256;
  const auto ref_px = random_floats(kSide * kSide, 5, 0.f, 255.f);
  std::vector<float> cur_px(ref_px.size());
  for (int y = 0; y < kSide; ++y)  // cur = ref shifted by (2, 1) px, so every block has a clear peak
    for (int x = 0; x < kSide; ++x) cur_px[y * kSide + x] = ref_px[std::max(0, y - 1) * kSide + std::max(0, x - 2)];
  const ImageView ref(ref_px.data(), kSide, kSide), cur(cur_px.data(), kSide, kSide);
  match::Settings settings;
  settings.block = n, settings.search = s, settings.threads = 1;
  const int step = n / 2;
  const match::BlockGrid grid{0, 0, step, (kSide - n) / step + 1, (kSide - n) / step + 1};
  const std::size_t count = static_cast<std::size_t>(grid.rows) * grid.cols;
  std::vector<double> u(2 * count), score(count);
  std::vector<std::uint8_t> status(count);
  for (auto _ : state) {
    match::match_grid(ref, cur, grid, nullptr, settings, match::PointResults{u.data(), score.data(), status.data()});
    benchmark::DoNotOptimize(u.data());
    benchmark::ClobberMemory();
  }
  state.SetItemsProcessed(state.iterations() * static_cast<std::int64_t>(count));
}

// The full search's cost per point against the step, one thread, a 256 x 256 pair. At steps that
// divide the block the cells are step x step pixels (m = 16 / step per block side); at step 16
// (m = 1) the blocks are searched one by one.
void BM_MatchGridStep(benchmark::State& state) {
  const int n = 16, s = 16, step = static_cast<int>(state.range(0));
  constexpr int kSide = 256;
  const auto ref_px = random_floats(kSide * kSide, 5, 0.f, 255.f);
  std::vector<float> cur_px(ref_px.size());
  for (int y = 0; y < kSide; ++y)  // cur = ref shifted by (2, 1) px
    for (int x = 0; x < kSide; ++x) cur_px[y * kSide + x] = ref_px[std::max(0, y - 1) * kSide + std::max(0, x - 2)];
  const ImageView ref(ref_px.data(), kSide, kSide), cur(cur_px.data(), kSide, kSide);
  match::Settings settings;
  settings.block = n, settings.search = s, settings.threads = 1, settings.shift_iterations = 2;
  const match::BlockGrid grid{0, 0, step, (kSide - n) / step + 1, (kSide - n) / step + 1};
  const std::size_t count = static_cast<std::size_t>(grid.rows) * grid.cols;
  std::vector<double> u(2 * count), score(count);
  std::vector<std::uint8_t> status(count);
  const LoopClock clock;
  for (auto _ : state) {
    match::match_grid(ref, cur, grid, nullptr, settings, match::PointResults{u.data(), score.data(), status.data()});
    benchmark::DoNotOptimize(u.data());
    benchmark::ClobberMemory();
  }
  state.SetItemsProcessed(state.iterations() * static_cast<std::int64_t>(count));
  state.counters["points"] = static_cast<double>(count);
  state.counters["cpu_us_per_point"] = 1e6 * clock.cpu_seconds() / (static_cast<double>(count) * state.iterations());
}

// A speckle pattern: Gaussian dots of radius ~2 px at random positions, evaluated exactly at
// (x - ux, y - uy), so the second image is the first translated by (ux, uy) with no interpolation.
std::vector<float> speckle(int side, double ux, double uy) {
  std::mt19937 gen(7);
  std::uniform_real_distribution<double> pos(-8.0, side + 8.0);
  const int dots = side * side / 12;
  std::vector<double> px(side * static_cast<std::size_t>(side), 20.0);
  constexpr double kRadius = 2.0, kReach = 7.0;
  for (int d = 0; d < dots; ++d) {
    const double cx = pos(gen) + ux, cy = pos(gen) + uy;
    for (int y = std::max(0, static_cast<int>(cy - kReach)); y <= std::min(side - 1, static_cast<int>(cy + kReach)); ++y)
      for (int x = std::max(0, static_cast<int>(cx - kReach)); x <= std::min(side - 1, static_cast<int>(cx + kReach)); ++x) {
        const double r2 = (x - cx) * (x - cx) + (y - cy) * (y - cy);
        px[static_cast<std::size_t>(y) * side + x] += 120.0 * std::exp(-r2 / (kRadius * kRadius));
      }
  }
  std::vector<float> out(px.size());
  for (std::size_t i = 0; i < px.size(); ++i) out[i] = static_cast<float>(std::min(255.0, px[i]));
  return out;
}

// Seeded propagation over a whole grid, one thread; reported per grid, with the CPU time per point.
void BM_MatchPropagate(benchmark::State& state) {
  const int kSide = static_cast<int>(state.range(0)), n = 32, step = 16, threads = static_cast<int>(state.range(1));
  const auto ref_px = speckle(kSide, 0.0, 0.0), cur_px = speckle(kSide, 5.3, -2.7);
  const ImageView ref(ref_px.data(), kSide, kSide), cur(cur_px.data(), kSide, kSide);
  match::Settings settings;
  settings.block = n, settings.search = 16, settings.threads = threads, settings.shift_iterations = 2;
  settings.min_score = 0.5, settings.min_std = 0.77;
  const int rows = (kSide - n) / step + 1, cols = rows;
  const std::size_t count = static_cast<std::size_t>(rows) * cols;
  std::vector<double> centres(2 * count);
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < cols; ++c) {
      centres[2 * (r * cols + c)] = c * step + 0.5 * (n - 1);
      centres[2 * (r * cols + c) + 1] = r * step + 0.5 * (n - 1);
    }
  std::vector<double> u(2 * count), score(count);
  std::vector<std::uint8_t> status(count);
  const LoopClock clock;
  for (auto _ : state) {
    match::match_propagate(ref, cur, centres.data(), rows, cols, nullptr, settings, match::PropagationSettings{},
                           match::PointResults{u.data(), score.data(), status.data()});
    benchmark::DoNotOptimize(u.data());
    benchmark::ClobberMemory();
  }
  state.SetItemsProcessed(state.iterations() * static_cast<std::int64_t>(count));
  state.counters["points"] = static_cast<double>(count);
  // The calling thread's CPU time: with 2 threads, half the work (read the wall time there).
  state.counters["cpu_us_per_point"] = 1e6 * clock.cpu_seconds() / (static_cast<double>(count) * state.iterations());
}

BENCHMARK(BM_CrossCorrelate)->ArgNames({"block", "search"})->ArgsProduct({{16, 32, 64}, {8, 16}});
BENCHMARK(BM_CsmEvaluate)->ArgNames({"block", "search"})->ArgsProduct({{16, 32, 64}, {8, 16}});
BENCHMARK(BM_MatchGrid)->ArgNames({"block", "search"})->ArgsProduct({{16, 32}, {8}})->Unit(benchmark::kMillisecond);
BENCHMARK(BM_MatchPropagate)
    ->ArgNames({"side", "threads"})
    ->Args({512, 1})
    ->Args({2048, 1})
    ->Args({2048, 2})
    ->UseRealTime()
    ->Unit(benchmark::kMillisecond);
BENCHMARK(BM_MatchGridStep)->ArgName("step")->Arg(16)->Arg(8)->Arg(4)->Arg(2)->Arg(1)->Unit(benchmark::kMillisecond);

std::string describe_peak() {
  const Peak& p = peak();
  char text[256];
  std::snprintf(text, sizeof text,
                "%.1f GFLOP/s = 1 core x %.0f MHz x 2 FMA units x %d float lanes (%s assumed) x 2 flops",
                p.flops() * 1e-9, p.mhz, p.lanes, p.isa);
  return text;
}

}  // namespace

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  const std::string assumption = describe_peak();
  std::fprintf(stderr, "FMA peak assumed for peak_frac: %s\n", assumption.c_str());
  if (peak().mhz <= 0) std::fprintf(stderr, "warning: no \"cpu MHz\" in /proc/cpuinfo: peak_frac is 0\n");
  benchmark::AddCustomContext("fma_peak", assumption);
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
