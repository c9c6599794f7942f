#pragma once
// The output file of `runs download` and `stream` (docs/CLI.md): written beside its target and
// renamed over it only when complete, so a download that fails or a stream that never starts
// leaves the file the user had as it was. Never lose recorded data.
#include <cstddef>
#include <cstdio>
#include <string>

namespace hasel::cli {

class ReplaceFile {
 public:
  enum class OnWriteError { kRemove, kKeep };
  /// Creates "<target>.partial-XXXXXX" beside the target (a rename within one directory is
  /// atomic), with the target's permissions or, for a new file, those of a new file. A target that
  /// exists and is not a regular file (/dev/stdout, a FIFO) is written directly: there is nothing
  /// to keep, and nothing could be created beside it. Throws std::runtime_error
  /// "OPTION: cannot write 'TARGET': REASON".
  ReplaceFile(std::string target, std::string option, OnWriteError on_write_error = OnWriteError::kRemove);
  ReplaceFile(const ReplaceFile&) = delete;
  ReplaceFile& operator=(const ReplaceFile&) = delete;
  /// Not committed: removes the temporary; the target is as it was.
  ~ReplaceFile();

  /// Buffered; an error shows at commit().
  void write(const char* data, std::size_t n);
  void write(const std::string& s) { write(s.data(), s.size()); }

  /// Flushes, syncs and closes the temporary, then renames it over the target. Throws
  /// std::runtime_error naming the option, the file and the reason; the target is then as it was,
  /// and the temporary removed, or kept (kKeep) with what was written, its name in the message.
  void commit();

  const std::string& target() const { return target_; }

 private:
  std::string target_, option_;
  std::string final_path_;  // the target, its symlinks followed
  std::string temp_;        // empty: writing the target directly
  OnWriteError on_write_error_;
  std::FILE* f_ = nullptr;
  int write_errno_ = 0;  // the first failed write's
  bool committed_ = false;
};

}  // namespace hasel::cli
