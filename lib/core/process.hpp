#pragma once
// Running another program (the PyTorch baseline script, the command under test) and collecting
// what it prints.
#include <string>

namespace magicvo {

// Runs `command` with /bin/sh; fills `output` with its stdout and stderr and returns its exit
// status (-1 when it could not run or ended by a signal).
int run_command(const std::string& command, std::string& output);

}  // namespace magicvo
