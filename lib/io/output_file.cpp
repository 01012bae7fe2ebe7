#include "io/output_file.hpp"

#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <iostream>
#include <regex>

#include <opencv2/imgcodecs.hpp>

#include "core/error.hpp"

namespace magicvo {

namespace fs = std::filesystem;

namespace {

std::string folder_of(const std::string& path) {
  const fs::path p(path);
  return p.has_parent_path() ? p.parent_path().string() : std::string(".");
}

// write(2) until every byte is out; returns 0 or the errno of the write that failed.
int write_fully(int fd, const char* data, size_t size) {
  while (size > 0) {
    const ssize_t written = ::write(fd, data, size);
    if (written < 0) {
      if (errno == EINTR) continue;
      return errno;
    }
    if (written == 0) return EIO;
    data += written, size -= size_t(written);
  }
  return 0;
}

int sync_folder(const std::string& folder) {
  const int fd = ::open(folder.c_str(), O_RDONLY | O_DIRECTORY);
  if (fd < 0) return errno;
  const int status = ::fsync(fd) == 0 ? 0 : errno;
  ::close(fd);
  // Some file systems cannot sync a directory; the rename has happened either way.
  return status == EINVAL || status == EROFS ? 0 : status;
}

}  // namespace

std::string temporary_name(const std::string& path, long pid) {
  const fs::path p(path);
  return (fs::path(folder_of(path)) / ("." + p.filename().string() + ".tmp-" + std::to_string(pid))).string();
}

void make_folders(const std::string& folder, const std::string& what) {
  std::error_code error;
  fs::create_directories(folder, error);
  std::error_code ignored;
  if (!error && fs::is_directory(folder, ignored)) return;
  fs::path part;
  for (const auto& piece : fs::path(folder)) {
    part /= piece;
    std::error_code reason;
    const fs::file_status status = fs::status(part, reason);
    if (reason && reason != std::errc::no_such_file_or_directory)
      fail("{} {}: cannot create it: {}: {}", what, folder, part.string(), reason.message());
    if (fs::exists(status) && !fs::is_directory(status))
      fail("{} {}: cannot create it: {} is a file, not a folder", what, folder, part.string());
  }
  fail("{} {}: cannot create it: {}", what, folder, error ? error.message() : "not a folder");
}

OutputFile::OutputFile(std::string path, std::string what, bool synced)
    : path_(std::move(path)), what_(std::move(what)), synced_(synced) {
  if (path_.empty()) fail("{}: no path given", what_);
  struct stat existing {};
  if (::stat(path_.c_str(), &existing) == 0 && S_ISDIR(existing.st_mode))
    fail("{} {}: not written: that is a folder", what_, path_);
  const std::string folder = folder_of(path_);
  make_folders(folder, fmt::format("{} {}: not written: its folder", what_, path_));
  temporary_ = temporary_name(path_, ::getpid());
  fd_ = ::open(temporary_.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd_ < 0) fail_with("creating " + temporary_, errno);
}

OutputFile::~OutputFile() { discard(); }

void OutputFile::discard() {
  if (fd_ >= 0) ::close(fd_), fd_ = -1;
  if (!temporary_.empty()) ::unlink(temporary_.c_str()), temporary_.clear();
}

void OutputFile::fail_with(const std::string& operation, int error_number) {
  discard();
  fail("{} {}: not written ({}: {}){}", what_, path_, operation, std::strerror(error_number),
       fs::exists(path_) ? "; the file there is unchanged" : "");
}

void OutputFile::write(const void* data, size_t size) {
  if (fd_ < 0) fail("{} {}: written after it was committed or discarded", what_, path_);
  if (const int error = write_fully(fd_, static_cast<const char*>(data), size)) fail_with("write", error);
}

void OutputFile::commit(const std::function<void()>& before_rename) {
  if (fd_ < 0) fail("{} {}: committed twice", what_, path_);
  if (synced_ && ::fsync(fd_) != 0) fail_with("fsync", errno);
  const int closed = ::close(fd_);
  fd_ = -1;
  if (closed != 0) fail_with("close", errno);
  try {
    if (before_rename) before_rename();
  } catch (...) {
    discard();
    throw;
  }
  if (::rename(temporary_.c_str(), path_.c_str()) != 0) fail_with("rename " + temporary_, errno);
  temporary_.clear();
  if (synced_)
    if (const int error = sync_folder(folder_of(path_)))
      fail("{} {}: written, but syncing its folder failed: {}", what_, path_, std::strerror(error));
}

void write_file(const std::string& path, std::string_view contents, const std::string& what, bool synced) {
  OutputFile file(path, what, synced);
  file.write(contents);
  file.commit();
}

void write_image(const std::string& path, const cv::Mat& image, const std::string& what, bool synced) {
  const std::string extension = fs::path(path).extension().string();
  std::vector<unsigned char> bytes;
  bool encoded = false;
  try {
    encoded = cv::imencode(extension.empty() ? ".png" : extension, image, bytes);
  } catch (const cv::Exception& error) {
    fail("{} {}: not written: OpenCV cannot encode it as {}: {}", what, path, extension, error.what());
  }
  if (!encoded) fail("{} {}: not written: OpenCV cannot encode it as {}", what, path, extension);
  OutputFile file(path, what, synced);
  file.write(bytes.data(), bytes.size());
  file.commit();
}

AppendFile::AppendFile(const std::string& path, bool truncate, std::string what) : path_(path), what_(std::move(what)) {
  fd_ = ::open(path.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC | (truncate ? O_TRUNC : 0), 0644);
  if (fd_ < 0) fail("{} {}: cannot open it for writing: {}", what_, path_, std::strerror(errno));
}

AppendFile::~AppendFile() {
  if (fd_ >= 0) ::close(fd_);
}

AppendFile::AppendFile(AppendFile&& other) noexcept
    : path_(std::move(other.path_)), what_(std::move(other.what_)), fd_(other.fd_) {
  other.fd_ = -1;
}

AppendFile& AppendFile::operator=(AppendFile&& other) noexcept {
  if (this != &other) {
    if (fd_ >= 0) ::close(fd_);
    path_ = std::move(other.path_), what_ = std::move(other.what_), fd_ = other.fd_;
    other.fd_ = -1;
  }
  return *this;
}

void AppendFile::append(std::string_view text) {
  if (fd_ < 0) fail("{}: not open", what_);
  if (const int error = write_fully(fd_, text.data(), text.size()))
    fail("{} {}: writing failed: {}", what_, path_, std::strerror(error));
}

std::vector<std::string> remove_stale_temporaries(const std::string& folder) {
  std::vector<std::string> removed;
  std::error_code error;
  if (!fs::is_directory(folder, error)) return removed;
  static const std::regex pattern(R"(^\..+\.tmp-([0-9]{1,10})$)");
  for (const auto& entry : fs::directory_iterator(folder, error)) {
    const std::string name = entry.path().filename().string();
    std::smatch match;
    if (!std::regex_match(name, match, pattern) || !entry.is_regular_file(error)) continue;
    const long pid = std::stol(match[1].str());
    if (pid == ::getpid()) continue;
    if (pid > 0 && (::kill(pid_t(pid), 0) == 0 || errno == EPERM)) continue;  // its writer is alive
    if (fs::remove(entry.path(), error)) removed.push_back(entry.path().string());
  }
  return removed;
}

namespace {

// Whether two paths name one file: the same resolved path, or (both existing) the same inode.
bool same_file(const fs::path& a, const fs::path& resolved_a, const fs::path& b, const fs::path& resolved_b) {
  if (resolved_a == resolved_b) return true;
  std::error_code error;
  return fs::exists(a, error) && fs::exists(b, error) && fs::equivalent(a, b, error);
}

fs::path resolved(const std::string& path) {
  std::error_code error;
  const fs::path canonical = fs::weakly_canonical(fs::absolute(path), error);
  return error ? fs::absolute(path).lexically_normal() : canonical;
}

}  // namespace

void check_outputs_apart(const std::vector<NamedPath>& inputs, const std::vector<NamedPath>& outputs) {
  std::vector<fs::path> out_paths;
  for (const auto& o : outputs) out_paths.push_back(resolved(o.path));
  for (size_t i = 0; i < outputs.size(); ++i) {
    for (size_t j = 0; j < i; ++j)
      if (same_file(outputs[i].path, out_paths[i], outputs[j].path, out_paths[j]))
        fail("{} and {} are one file ({}): one would overwrite the other", outputs[j].role, outputs[i].role,
             outputs[i].path);
  }
  for (const auto& input : inputs) {
    const fs::path in_path = resolved(input.path);
    for (size_t i = 0; i < outputs.size(); ++i)
      if (same_file(input.path, in_path, outputs[i].path, out_paths[i]))
        fail("{} {} is {} ({}): an input is never overwritten; write it elsewhere", outputs[i].role, outputs[i].path,
             input.role, input.path);
  }
}

bool flush_standard_output() {
  std::cout.flush();
  errno = 0;
  if (std::fflush(stdout) == 0 && !std::ferror(stdout) && std::cout.good()) return true;
  const int error = errno;  // 0 when the failing write was an earlier one, inside a print
  std::fprintf(stderr, "error: writing standard output failed%s%s: what the command printed is incomplete\n",
               error ? ": " : "", error ? std::strerror(error) : "");
  return false;
}

}  // namespace magicvo
