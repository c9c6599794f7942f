#include "hasel/service/fault_log_tail.h"

#include <sys/stat.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>

#include <nlohmann/json.hpp>

namespace hasel::service {

namespace {
constexpr std::size_t kBlock = 64 * 1024;

std::string strip_black_box(std::string line) {
  try {
    auto j = nlohmann::ordered_json::parse(line);
    if (j.is_object() && j.contains("black_box")) {
      j.erase("black_box");
      return j.dump();
    }
  } catch (const nlohmann::json::exception&) {
    // not JSON (a line written by hand, or from a torn write that another line followed): as it is
  }
  return line;
}
}  // namespace

FaultLogPage FaultLogTail::read(std::uint32_t max_entries, bool include_black_box, std::size_t max_bytes) {
  FaultLogPage page;
  std::ifstream f(path_, std::ios::binary);
  std::error_code ec;
  const std::uint64_t size = f ? std::filesystem::file_size(path_, ec) : 0;
  if (!f || ec) return page;
  struct stat st {};
  const bool known = ::stat(path_.c_str(), &st) == 0;
  const auto ino = known ? static_cast<std::uint64_t>(st.st_ino) : 0, dev = known ? static_cast<std::uint64_t>(st.st_dev) : 0;
  if (size < counted_bytes_ || ino != inode_ || dev != device_) counted_bytes_ = counted_entries_ = 0;  // replaced or truncated
  inode_ = ino;
  device_ = dev;

  // 1. Count the entries appended since the last call (complete lines only; empty ones skipped).
  {
    f.seekg(static_cast<std::streamoff>(counted_bytes_));
    std::string buf(kBlock, '\0');
    std::uint64_t pos = counted_bytes_;
    bool line_has_text = false;
    while (pos < size) {
      const auto n = static_cast<std::size_t>(std::min<std::uint64_t>(kBlock, size - pos));
      f.read(buf.data(), static_cast<std::streamsize>(n));
      const auto got = static_cast<std::size_t>(f.gcount());
      if (got == 0) break;
      for (std::size_t i = 0; i < got; ++i) {
        if (buf[i] == '\n') {
          if (line_has_text) ++counted_entries_;
          line_has_text = false;
          counted_bytes_ = pos + i + 1;
        } else {
          line_has_text = true;
        }
      }
      pos += got;
    }
    // A last line without its newline is not an entry yet: the log thread may be writing it (an
    // e-stop's black box is tens of kB), or a kill tore it. Regression (a busy CI run): it was
    // returned as it was, half a black box in a stripped page, and torn JSON to every client.
    page.total_entries = counted_entries_;
    f.clear();
  }

  // 2. Walk back from the end, a block at a time, taking whole lines newest first.
  std::vector<std::string> newest_first;
  std::size_t bytes = 0;
  std::string carry;  // the start of a line whose beginning lies in an earlier block
  std::uint64_t end = counted_bytes_;  // the end of the last whole line
  bool full = max_entries == 0;
  const auto take = [&](std::string line) {
    if (line.empty() || full) return;
    if (!include_black_box) line = strip_black_box(std::move(line));
    if (bytes + line.size() > max_bytes) {
      full = true;
      return;
    }
    bytes += line.size();
    newest_first.push_back(std::move(line));
    if (newest_first.size() >= max_entries) full = true;
  };
  std::string block;
  while (end > 0 && !full) {
    const std::uint64_t start = end > kBlock ? end - kBlock : 0;
    block.assign(static_cast<std::size_t>(end - start), '\0');
    f.seekg(static_cast<std::streamoff>(start));
    f.read(block.data(), static_cast<std::streamsize>(block.size()));
    if (static_cast<std::size_t>(f.gcount()) != block.size()) break;
    const std::size_t fresh = block.size();  // carry holds no '\n': scan only the new bytes
    block += carry;
    std::size_t stop = block.size();
    for (std::size_t i = fresh; i-- > 0 && !full;) {
      if (block[i] != '\n') continue;
      take(block.substr(i + 1, stop - i - 1));
      stop = i;
    }
    carry = block.substr(0, stop);
    end = start;
  }
  if (!full) take(std::move(carry));  // the file's first line
  page.json_lines.assign(newest_first.rbegin(), newest_first.rend());
  return page;
}

}  // namespace hasel::service
