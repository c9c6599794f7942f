#include "hasel/service/work_queue.h"

namespace hasel::service {

WorkQueue::WorkQueue(std::size_t capacity) : capacity_(capacity), thread_([this] { run(); }) {}

WorkQueue::~WorkQueue() { stop(); }

bool WorkQueue::post(Job job) {
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (stopping_ || jobs_.size() + busy_ >= capacity_) return false;
    jobs_.push_back(std::move(job));
  }
  cv_.notify_one();
  return true;
}

void WorkQueue::stop() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (stopping_ && !thread_.joinable()) return;
    stopping_ = true;
  }
  cancel_.store(true, std::memory_order_relaxed);
  cv_.notify_one();
  if (thread_.joinable()) thread_.join();
}

void WorkQueue::run() {
  std::unique_lock<std::mutex> lock(mu_);
  for (;;) {
    cv_.wait(lock, [this] { return stopping_ || !jobs_.empty(); });
    if (jobs_.empty()) return;  // stopping, nothing left
    Job job = std::move(jobs_.front());
    jobs_.pop_front();
    ++busy_;
    const bool cancelled = stopping_;
    lock.unlock();
    job(cancelled);
    job = nullptr;  // whatever it captured goes here, outside the lock
    lock.lock();
    --busy_;
  }
}

}  // namespace hasel::service
