// The library's own thread pool: std::threads that run the kernel's row tiles. One pool per
// process (rebuilt in a forked child), shared by concurrent callers; each call says how many
// threads may work on it, the calling thread being one of them. A thread that cannot be started
// (std::system_error) is not an error: the call runs on the threads the pool has, at worst on
// the caller alone, with the same results (tiles never depend on the thread count).
#include <errno.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <deque>
#include <mutex>
#include <string>
#include <system_error>
#include <thread>
#include <vector>

#if defined(__x86_64__) || defined(__i386__)
#include <xmmintrin.h>
#endif

#include "hdao_internal.h"

namespace hdao {
namespace {

// Denormals flushed inside the kernel's threads only: FTZ (0x8000) and DAZ (0x0040) in MXCSR.
struct FlushDenormals {
#if defined(__x86_64__) || defined(__i386__)
  unsigned saved;
  FlushDenormals() : saved(_mm_getcsr()) { _mm_setcsr(saved | 0x8040u); }
  ~FlushDenormals() { _mm_setcsr(saved); }
#endif
};

struct Job {
  TaskFn fn;
  void* ctx;
  int64_t n_tasks;
  int max_helpers;
  std::atomic<int64_t> next{0};
  int joined = 0;  // helpers that took a slot (guarded by the pool mutex)
  int active = 0;  // helpers still running (guarded by the pool mutex)
  std::condition_variable left;
};

void run_tasks(Job* job, int slot) {
  FlushDenormals flush;
  for (;;) {
    const int64_t t = job->next.fetch_add(1, std::memory_order_relaxed);
    if (t >= job->n_tasks) break;
    job->fn(job->ctx, t, slot);
  }
}

class Pool {
 public:
  void run(int n_threads, int64_t n_tasks, TaskFn fn, void* ctx) {
    const int helpers = (int)std::min<int64_t>(n_threads, n_tasks) - 1;
    if (helpers <= 0) {
      Job job;
      job.fn = fn, job.ctx = ctx, job.n_tasks = n_tasks, job.max_helpers = 0;
      run_tasks(&job, 0);
      return;
    }
    Job job;
    job.fn = fn, job.ctx = ctx, job.n_tasks = n_tasks;
    {
      std::lock_guard<std::mutex> lock(mu_);
      job.max_helpers = grow(helpers);
      if (job.max_helpers > 0) jobs_.push_back(&job);
    }
    if (job.max_helpers == 0) {
      run_tasks(&job, 0);
      return;
    }
    cv_.notify_all();
    run_tasks(&job, 0);
    std::unique_lock<std::mutex> lock(mu_);
    // No helper may join once the caller has finished its share: take the job off the queue.
    auto it = std::find(jobs_.begin(), jobs_.end(), &job);
    if (it != jobs_.end()) jobs_.erase(it);
    job.left.wait(lock, [&] { return job.active == 0; });
  }

 private:
  // Starts workers up to n; returns how many there are (fewer when a start fails).
  int grow(int n) {
    while ((int)threads_ < n) {
      try {
        start_worker();
      } catch (const std::system_error&) {
        break;
      }
      ++threads_;
    }
    return std::min((int)threads_, n);
  }

  void start_worker() {
    // Test-only: HDAO_TEST_FAIL_THREAD_START=N makes every start after the first N workers
    // fail as an exhausted system would, so the fallback can be tested.
    static const long fail_after = [] {
      const char* s = getenv("HDAO_TEST_FAIL_THREAD_START");
      return s && *s ? strtol(s, nullptr, 10) : -1L;
    }();
    if (fail_after >= 0 && (long)threads_ >= fail_after)
      throw std::system_error(EAGAIN, std::generic_category(), "thread start (test injection)");
    std::thread(&Pool::worker, this).detach();
  }

  void worker() {
    std::unique_lock<std::mutex> lock(mu_);
    for (;;) {
      cv_.wait(lock, [&] { return !jobs_.empty(); });
      Job* job = jobs_.front();
      const int slot = ++job->joined;
      if (job->joined == job->max_helpers) jobs_.pop_front();
      ++job->active;
      lock.unlock();
      run_tasks(job, slot);
      lock.lock();
      if (--job->active == 0) job->left.notify_all();
    }
  }

  std::mutex mu_;
  std::condition_variable cv_;
  std::deque<Job*> jobs_;
  size_t threads_ = 0;
};

// Leaked on purpose: detached workers may still wait on it while the process exits.
Pool* g_pool = nullptr;
std::once_flag g_once;

void after_fork_child() { g_pool = new Pool(); }  // the parent's workers do not exist here

Pool& pool() {
  std::call_once(g_once, [] {
    g_pool = new Pool();
    pthread_atfork(nullptr, nullptr, after_fork_child);
  });
  return *g_pool;
}

}  // namespace

void parallel_for(int n_threads, int64_t n_tasks, TaskFn fn, void* ctx) {
  if (n_tasks <= 0) return;
  pool().run(std::max(1, n_threads), n_tasks, fn, ctx);
}

int env_threads(const char** why) {
  thread_local std::string message;
  const char* s = getenv("HDAO_NUM_THREADS");
  if (!s || !*s) return 0;
  char* end = nullptr;
  errno = 0;
  const long n = strtol(s, &end, 10);
  while (end && (*end == ' ' || *end == '\t' || *end == '\n')) ++end;
  if (errno || end == s || *end || n < 1 || n > kMaxThreads) {
    message = "HDAO_NUM_THREADS: expected a whole number of threads in 1.." +
              std::to_string(kMaxThreads) + ", got '" + s + "'";
    if (why) *why = message.c_str();
    return -1;
  }
  return (int)n;
}

int default_threads() {
  const int e = env_threads(nullptr);
  if (e > 0) return e;
  const unsigned n = std::thread::hardware_concurrency();
  return n > 0 ? (int)std::min<unsigned>(n, kMaxThreads) : 1;
}

}  // namespace hdao
