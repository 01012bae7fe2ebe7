#pragma once
// The one checked output path: every file the library and the tool write (poses, plots, logs,
// JSON, checkpoints, tuning files, datasets they make) goes through here. A file is written whole
// or not at all: the bytes go to a temporary beside it, named for this process
// (".<name>.tmp-<pid>"), every write, the fsync and the close are checked, and only then is the
// temporary renamed over the path. On any failure the temporary is removed, the path holds what it
// held before, and an Error names the path and the operating system's reason.
#include <cstddef>
#include <functional>
#include <string>
#include <string_view>
#include <vector>

namespace cv {
class Mat;
}

namespace magicvo {

class OutputFile {
 public:
  // Creates the temporary (and the path's folder). `what` names the file in errors ("checkpoint",
  // "poses file"); the path is always named too.
  // `synced`: fsync before the rename, so the file survives a power cut too (checkpoints, logs,
  // results); frames a command can make again skip it.
  explicit OutputFile(std::string path, std::string what = "output file", bool synced = true);
  ~OutputFile();  // a file never committed: its temporary is removed
  OutputFile(const OutputFile&) = delete;
  OutputFile& operator=(const OutputFile&) = delete;

  void write(const void* data, size_t size);
  void write(std::string_view text) { write(text.data(), text.size()); }
  // Syncs and closes the temporary, runs `before_rename` (a checkpoint keeps its previous one
  // there), renames the temporary over the path and syncs the folder.
  void commit(const std::function<void()>& before_rename = {});

  const std::string& path() const { return path_; }
  const std::string& temporary() const { return temporary_; }

 private:
  [[noreturn]] void fail_with(const std::string& operation, int error_number);
  void discard();
  std::string path_, what_, temporary_;
  bool synced_;
  int fd_ = -1;
};

// Creates `folder` and the folders above it. Fails naming `what` ("output folder"), the folder and
// the part of its path in the way: a file where a folder belongs, a link that loops, a folder that
// cannot be written (std::filesystem's own words were "File exists" and nothing more).
void make_folders(const std::string& folder, const std::string& what);

// The whole of `contents` into `path`, through an OutputFile.
void write_file(const std::string& path, std::string_view contents, const std::string& what = "output file",
                bool synced = true);

// An image encoded by OpenCV in the format its extension names (.png when it has none), through
// an OutputFile.
void write_image(const std::string& path, const cv::Mat& image, const std::string& what = "image", bool synced = true);

// A file that grows by whole lines during a run (the training logs): each append is written and
// checked at once (O_APPEND), so a line is in the file or the run stops naming the file.
class AppendFile {
 public:
  AppendFile() = default;
  AppendFile(const std::string& path, bool truncate, std::string what = "log");
  ~AppendFile();
  AppendFile(AppendFile&& other) noexcept;
  AppendFile& operator=(AppendFile&& other) noexcept;
  void append(std::string_view text);

 private:
  std::string path_, what_;
  int fd_ = -1;
};

// The temporary name OutputFile uses for `path` in process `pid`.
std::string temporary_name(const std::string& path, long pid);
// Removes the temporaries (".<name>.tmp-<pid>") in `folder` whose process is no longer alive
// (a run killed mid-write leaves one); returns the paths removed.
std::vector<std::string> remove_stale_temporaries(const std::string& folder);

// A path a command reads or writes, with what it is to the user ("--out", "the ground truth").
struct NamedPath {
  std::string role, path;
};
// Inputs are never overwritten: fails, naming both, when an output resolves (through links, `..`
// and hard links) to one of the inputs or to another output.
void check_outputs_apart(const std::vector<NamedPath>& inputs, const std::vector<NamedPath>& outputs);

// Checks standard output at exit: what the commands printed reached it (a full disk, /dev/full or
// a closed pipe are reported). Returns false, after saying so on stderr, when it did not.
bool flush_standard_output();

}  // namespace magicvo
