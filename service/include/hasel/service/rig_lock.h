#pragma once
// An exclusive lock on the rig for the life of the process: flock(LOCK_EX | LOCK_NB) on a file
// the backend names, with the holder's PID written into it. A second shoulderd on the same rig
// finds the lock taken and refuses to start, naming the holder. The kernel drops the lock when
// the process dies (even kill -9), so a stale file never blocks a restart.
#include <string>

namespace hasel::service {

class RigLock {
 public:
  /// Throws IoError: the lock is held by another process (naming its PID), or the file cannot
  /// be opened.
  explicit RigLock(const std::string& path);
  ~RigLock();
  RigLock(const RigLock&) = delete;
  RigLock& operator=(const RigLock&) = delete;
  const std::string& path() const { return path_; }

 private:
  std::string path_;
  int fd_ = -1;
};

}  // namespace hasel::service
