#include "core/process.hpp"

#include <sys/wait.h>

#include <cstdio>

namespace magicvo {

int run_command(const std::string& command, std::string& output) {
  output.clear();
  FILE* pipe = popen((command + " 2>&1").c_str(), "r");
  if (!pipe) return -1;
  char buffer[4096];
  size_t read;
  while ((read = fread(buffer, 1, sizeof buffer, pipe)) > 0) output.append(buffer, read);
  const int status = pclose(pipe);
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

uint64_t host_available_bytes() {
  uint64_t available = 0;
  if (FILE* meminfo = std::fopen("/proc/meminfo", "r")) {
    char line[256];
    unsigned long long kib = 0;
    while (std::fgets(line, sizeof line, meminfo))
      if (std::sscanf(line, "MemAvailable: %llu kB", &kib) == 1) available = uint64_t(kib) << 10;
    std::fclose(meminfo);
  }
  unsigned long long limit = 0, used = 0;
  FILE* max = std::fopen("/sys/fs/cgroup/memory.max", "r");
  FILE* current = std::fopen("/sys/fs/cgroup/memory.current", "r");
  if (max && current && std::fscanf(max, "%llu", &limit) == 1 && std::fscanf(current, "%llu", &used) == 1 &&
      limit > used && (available == 0 || limit - used < available))
    available = limit - used;  // "max" (no limit) does not scan as a number
  if (max) std::fclose(max);
  if (current) std::fclose(current);
  return available;
}

}  // namespace magicvo
