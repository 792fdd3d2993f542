// Scratch blocks of the kernel's calls. Large blocks are kept for the next call: the OS faults
// in and zeroes a fresh large allocation page by page, which costs more than a call at a pixel
// sample does, and a fit calls the kernel thousands of times at one shape. At most
// kKeepBlocks blocks and kKeepBytes bytes are kept; hdao_scratch_release frees them.
#include <stdlib.h>

#include <mutex>
#include <vector>

#include "hdao_internal.h"

namespace hdao {
namespace {

constexpr size_t kHeader = 64;                // holds the capacity; keeps malloc's alignment
constexpr size_t kMinKept = size_t(1) << 20;  // smaller blocks: malloc reuses them itself
constexpr size_t kKeepBlocks = 16;
constexpr size_t kKeepBytes = size_t(1) << 31;

struct Pool {
  std::mutex mu;
  std::vector<char*> kept;  // header addresses, oldest first
  size_t bytes = 0;
};

Pool& pool() {
  static Pool* p = new Pool;  // never destroyed: calls may run during interpreter exit
  return *p;
}

size_t capacity(const char* h) { return *(const size_t*)h; }

}  // namespace

void* scratch_alloc(size_t bytes) {
  if (bytes >= kMinKept) {
    Pool& p = pool();
    std::lock_guard<std::mutex> lock(p.mu);
    // the smallest kept block that fits, if it is not more than twice the request
    size_t best = p.kept.size();
    for (size_t i = 0; i < p.kept.size(); ++i) {
      const size_t cap = capacity(p.kept[i]);
      if (cap >= bytes && cap / 2 <= bytes &&
          (best == p.kept.size() || cap < capacity(p.kept[best])))
        best = i;
    }
    if (best < p.kept.size()) {
      char* h = p.kept[best];
      p.kept.erase(p.kept.begin() + (ptrdiff_t)best);
      p.bytes -= capacity(h);
      return h + kHeader;
    }
  }
  char* h = (char*)malloc(kHeader + (bytes ? bytes : 1));
  if (!h) return nullptr;
  *(size_t*)h = bytes;
  return h + kHeader;
}

void scratch_free(void* ptr) {
  if (!ptr) return;
  char* h = (char*)ptr - kHeader;
  const size_t cap = capacity(h);
  if (cap < kMinKept || cap > kKeepBytes) {
    free(h);
    return;
  }
  Pool& p = pool();
  std::vector<char*> drop;
  {
    std::lock_guard<std::mutex> lock(p.mu);
    p.kept.push_back(h);
    p.bytes += cap;
    while (p.kept.size() > kKeepBlocks || p.bytes > kKeepBytes) {
      drop.push_back(p.kept.front());
      p.bytes -= capacity(p.kept.front());
      p.kept.erase(p.kept.begin());
    }
  }
  for (char* d : drop) free(d);
}

}  // namespace hdao

extern "C" int64_t hdao_scratch_kept(void) {
  hdao::Pool& p = hdao::pool();
  std::lock_guard<std::mutex> lock(p.mu);
  return (int64_t)p.bytes;
}

extern "C" void hdao_scratch_release(void) {
  hdao::Pool& p = hdao::pool();
  std::vector<char*> drop;
  {
    std::lock_guard<std::mutex> lock(p.mu);
    drop.swap(p.kept);
    p.bytes = 0;
  }
  for (char* d : drop) free(d);
}
