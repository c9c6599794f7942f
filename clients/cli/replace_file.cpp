#include "replace_file.h"

#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <stdexcept>
#include <system_error>
#include <utility>

namespace hasel::cli {

namespace {

/// The mode a new file gets. umask() only sets it, so it is set back at once; no other thread of
/// shoulderctl creates files (the signal watcher and the heartbeat do not).
mode_t new_file_mode() {
  const mode_t mask = ::umask(0);
  ::umask(mask);
  return static_cast<mode_t>(0666 & ~mask);
}

}  // namespace

ReplaceFile::ReplaceFile(std::string target, std::string option, OnWriteError on_write_error)
    : target_(std::move(target)), option_(std::move(option)), final_path_(target_), on_write_error_(on_write_error) {
  const auto fail = [this](const char* what) {
    return std::runtime_error(option_ + ": " + what + " '" + target_ + "': " + std::strerror(errno));
  };
  // Writing through a symlink replaced the file it names; so does the rename, beside that file.
  std::error_code ec;
  if (std::filesystem::is_symlink(target_, ec)) {
    const auto real = std::filesystem::canonical(target_, ec);  // fails when dangling: replace the link
    if (!ec) final_path_ = real.string();
  }
  struct stat st {};
  const bool exists = ::stat(final_path_.c_str(), &st) == 0;
  if (exists && !S_ISREG(st.st_mode)) {
    f_ = std::fopen(final_path_.c_str(), "wb");
    if (f_ == nullptr) throw fail("cannot write");
    return;
  }
  std::string name = final_path_ + ".partial-XXXXXX";
  const int fd = ::mkstemp(name.data());
  if (fd < 0) throw fail("cannot write");
  temp_ = name;
  // mkstemp creates it 0600, which the rename would give the target: take the target's mode.
  if (::fchmod(fd, exists ? (st.st_mode & 0777) : new_file_mode()) != 0 || (f_ = ::fdopen(fd, "wb")) == nullptr) {
    const auto e = fail("cannot write");
    ::close(fd);
    ::unlink(temp_.c_str());
    throw e;
  }
}

ReplaceFile::~ReplaceFile() {
  if (f_ != nullptr) std::fclose(f_);
  if (!committed_ && !temp_.empty()) ::unlink(temp_.c_str());
}

void ReplaceFile::write(const char* data, std::size_t n) {
  if (n > 0 && std::fwrite(data, 1, n, f_) != n && write_errno_ == 0) write_errno_ = errno != 0 ? errno : EIO;
}

void ReplaceFile::commit() {
  int err = write_errno_;
  if (std::fflush(f_) != 0 && err == 0) err = errno;
  if (err == 0 && !temp_.empty() && ::fsync(::fileno(f_)) != 0) err = errno;  // the data on disk before the name
  if (std::fclose(f_) != 0 && err == 0) err = errno;
  f_ = nullptr;
  const auto fail = [this](const std::string& what, int e) {
    return std::runtime_error(option_ + ": " + what + ": " + std::strerror(e));
  };
  if (err != 0) {
    if (temp_.empty()) throw fail("writing '" + target_ + "' failed", err);
    if (on_write_error_ == OnWriteError::kRemove) throw fail("writing '" + target_ + "' failed (it is as it was)", err);
    committed_ = true;  // kept: the destructor leaves it
    throw fail("writing '" + target_ + "' failed (it is as it was; what was written is in '" + temp_ + "')", err);
  }
  if (!temp_.empty() && ::rename(temp_.c_str(), final_path_.c_str()) != 0) {
    err = errno;
    if (on_write_error_ == OnWriteError::kRemove) throw fail("cannot replace '" + target_ + "'", err);
    committed_ = true;
    throw fail("cannot replace '" + target_ + "' (what was written is in '" + temp_ + "')", err);
  }
  committed_ = true;
}

}  // namespace hasel::cli
