#pragma once
// What the trainer's tests share (test_trainer.cpp, test_distributed.cpp, ...): scratch folders,
// the tiny dataset rendered once per process, a tiny run trained in process, the tiny config with
// keys changed, a checkpoint's contents, and the command-line program run in a child process.
#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <string>
#include <thread>
#include <vector>

#include "core/error.hpp"
#include "datasets/synth.hpp"
#include "io/hdf5.hpp"
#include "test_support.hpp"
#include "trainers/trainer.hpp"

namespace magicvo {

namespace fs = std::filesystem;

inline const std::string kTinyConfig = std::string(MAGICVO_SOURCE_DIR) + "/configs/tiny.yaml";

inline fs::path scratch(const std::string& name) {
  const fs::path path = fs::temp_directory_path() / ("magicvo-trainer-" + name + "-" + std::to_string(::getpid()));
  fs::remove_all(path);
  fs::create_directories(path);
  return path;
}

// Training sequence 00 (60 frames) and validation sequence 01 (40 frames) at the tiny size.
inline const std::string& dataset() {
  static const std::string root = [] {
    const fs::path r = scratch("data");
    render_sequence(r.string(), "00", generate_car_trajectory({60, 1, 10.0}), {128, 64, 1, 1, 0});
    render_sequence(r.string(), "01", generate_car_trajectory({40, 2, 10.0}), {128, 64, 2, 1, 0});
    return r.string();
  }();
  return root;
}

// The tiny config (or `config`) trained on dataset() into `out` for `max_steps`, quietly.
inline TrainResult train(const std::string& out, size_t max_steps, const std::string& resume = "",
                         const std::string& config = kTinyConfig) {
  TrainOptions options;
  options.config = config;
  options.data = dataset();
  options.out = out;
  options.max_steps = max_steps;
  options.resume = resume;
  options.quiet = true;
  return run_training(options);
}

// `magicvo ARGUMENTS` in a child process: its output, stdout and stderr together; its exit status.
inline std::string cli(const std::string& arguments, int* status) {
  std::string output;
  *status = testing::run_command(std::string(MAGICVO_CLI_PATH) + " " + arguments, output);
  return output;
}

// The tiny config with `keys` ("train.checkpoint_every" -> "2") set, written into `folder`.
inline std::string config_with(const fs::path& folder, const std::string& name,
                        const std::vector<std::pair<std::string, std::string>>& keys) {
  std::ifstream base(kTinyConfig);
  std::string text(std::istreambuf_iterator<char>(base), {});
  for (const auto& [dotted, value] : keys) {
    const std::string section = dotted.substr(0, dotted.find('.')), key = dotted.substr(dotted.find('.') + 1);
    size_t at = text.find("\n" + section + ":\n");
    if (at == std::string::npos) {
      text += "\n" + section + ":\n  " + key + ": " + value + "\n";
      continue;
    }
    at += section.size() + 3;
    size_t end = text.find("\n", at);
    for (size_t line = at; line < text.size() && text.compare(line, 2, "  ") == 0; line = end + 1) {
      end = text.find("\n", line);
      if (text.compare(line, key.size() + 3, "  " + key + ":") == 0) {
        text.replace(line, end - line, "  " + key + ": " + value);
        at = std::string::npos;
        break;
      }
    }
    if (at != std::string::npos) text.insert(at, "  " + key + ": " + value + "\n");
  }
  const fs::path path = folder / (name + ".yaml");
  std::ofstream(path) << text;
  return path.string();
}


// Every dataset of /model and /optimizer, and the stream and loader state.
inline std::map<std::string, std::vector<double>> contents(const std::string& checkpoint) {
  const Hdf5File file(checkpoint, Hdf5File::Mode::kRead);
  std::map<std::string, std::vector<double>> out;
  std::function<void(const std::string&)> walk = [&](const std::string& group) {
    for (const auto& name : file.list(group)) {
      const std::string path = group + "/" + name;
      if (path == "/config" || path == "/optimizer/type") continue;
      bool is_group = true;
      try {
        out[path] = file.read<double>(path);
        is_group = false;
      } catch (const Error&) {
      }
      if (is_group) walk(path);
    }
  };
  for (const char* group : {"/model", "/optimizer", "/rng", "/loader", "/train"}) walk(group);
  return out;
}

// Runs `program` (argv[0], a path) in a child process with extra environment, its stdout and
// stderr into `output_file`; returns its pid.
inline pid_t spawn_program(const std::vector<std::string>& program, const std::vector<std::string>& environment,
                    const std::string& output_file) {
  const pid_t pid = fork();
  if (pid == 0) {
    for (const auto& e : environment) putenv(const_cast<char*>(e.c_str()));
    const int fd = ::open(output_file.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    dup2(fd, 1);
    dup2(fd, 2);
    std::vector<char*> argv;
    for (const auto& a : program) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    execv(argv[0], argv.data());
    _exit(127);
  }
  return pid;
}

// Runs `magicvo <arguments>` in a child process with extra environment; returns its pid.
inline pid_t spawn(const std::vector<std::string>& arguments, const std::vector<std::string>& environment,
            const std::string& output_file) {
  std::vector<std::string> program = {MAGICVO_CLI_PATH};
  program.insert(program.end(), arguments.begin(), arguments.end());
  return spawn_program(program, environment, output_file);
}

inline std::string read_file(const fs::path& path) {
  std::ifstream file(path);
  return std::string(std::istreambuf_iterator<char>(file), {});
}

template <typename Condition>
inline bool wait_for(Condition condition, double seconds) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
  while (std::chrono::steady_clock::now() < deadline) {
    if (condition()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return false;
}

// Freezes process `pid` (SIGSTOP) at the first moment `condition` holds: a real point of its work,
// not a pause it was told to make. The condition is polled without sleeping, then checked again
// once the process has stopped; if the process moved on in between, it continues and the wait goes
// on. True when the process is stopped with the condition holding (SIGCONT or SIGKILL it then).
template <typename Condition>
inline bool stop_when(pid_t pid, Condition condition, double seconds) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
  while (std::chrono::steady_clock::now() < deadline) {
    if (!condition()) continue;
    kill(pid, SIGSTOP);
    int status = 0;
    if (waitpid(pid, &status, WUNTRACED) != pid || !WIFSTOPPED(status)) return false;  // it ended first
    if (condition()) return true;
    kill(pid, SIGCONT);
  }
  return false;
}

}  // namespace magicvo
