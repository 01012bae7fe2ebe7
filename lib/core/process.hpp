#pragma once
// Running another program (the PyTorch baseline script, the command under test) and collecting
// what it prints.
#include <cstdint>
#include <string>

namespace magicvo {

// The memory this process could still take: MemAvailable of /proc/meminfo, less where a cgroup
// limit (memory.max) is nearer; 0 when neither can be read.
uint64_t host_available_bytes();

// Runs `command` with /bin/sh; fills `output` with its stdout and stderr and returns its exit
// status (-1 when it could not run or ended by a signal).
int run_command(const std::string& command, std::string& output);

}  // namespace magicvo
