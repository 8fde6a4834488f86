// A thread barrier that blocks instead of spinning, for parallel loops that meet often around
// short serial steps (the waves of match_propagate). OpenMP's barriers spin-wait first (libgomp:
// some 300k polls by default); on a loaded machine the early thread then burns its time slice
// while the late one waits for a core, and propagation's ~25 meetings per call cost ~1/3 of its
// CPU time. A blocked thread costs nothing and wakes in microseconds.
#pragma once

#include <condition_variable>
#include <cstdint>
#include <mutex>

namespace optistrain {

class BlockingBarrier {
 public:
  explicit BlockingBarrier(int count) : count_(count) {}

  // Returns once all `count` threads have called it (for this round). Everything a thread wrote
  // before its call is visible to every thread after theirs (the mutex orders them).
  void wait() {
    std::unique_lock<std::mutex> lock(mutex_);
    const std::uint64_t round = round_;
    if (++arrived_ == count_) {
      arrived_ = 0, ++round_;
      lock.unlock();
      released_.notify_all();
      return;
    }
    released_.wait(lock, [&] { return round_ != round; });
  }

 private:
  std::mutex mutex_;
  std::condition_variable released_;
  const int count_;
  int arrived_ = 0;
  std::uint64_t round_ = 0;
};

}  // namespace optistrain
