#pragma once
// Where expensive request work runs (building and validating a trajectory of 100 000 waypoints):
// one worker thread of its own, never one of gRPC's, so it cannot starve heartbeats, leases or an
// e-stop. Bounded: a job beyond `capacity` is refused at once (the caller answers
// RESOURCE_EXHAUSTED). stop() raises the cancel flag that long jobs poll, runs every job left
// with `cancelled` true (so each can still answer its caller), and joins: shutdown waits at most
// for one job to notice the flag.
#include <atomic>
#include <condition_variable>
#include <cstddef>
#include <deque>
#include <functional>
#include <mutex>
#include <thread>

namespace hasel::service {

class WorkQueue {
 public:
  /// A job gets `cancelled`: true when the queue is stopping and the job should only answer.
  using Job = std::function<void(bool cancelled)>;
  explicit WorkQueue(std::size_t capacity);
  ~WorkQueue();
  WorkQueue(const WorkQueue&) = delete;
  WorkQueue& operator=(const WorkQueue&) = delete;

  /// False when `capacity` jobs are queued or running, or the queue has stopped.
  bool post(Job job);
  /// The flag a running job polls (check_motion_limits takes it).
  const std::atomic<bool>& cancel_flag() const { return cancel_; }
  void stop();
  std::size_t capacity() const { return capacity_; }

 private:
  void run();
  const std::size_t capacity_;
  std::mutex mu_;
  std::condition_variable cv_;
  std::deque<Job> jobs_;
  std::size_t busy_ = 0;
  bool stopping_ = false;
  std::atomic<bool> cancel_{false};
  std::thread thread_;
};

}  // namespace hasel::service
