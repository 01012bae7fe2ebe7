#pragma once
// The files the project ships beside the command (the configurations, the PyTorch baseline
// script), for the options that default to one. An installed `magicvo` (P/bin/magicvo) takes them
// from P/share/magicvo, found from the program's own path, so an install never needs the source
// tree; the program in its build tree takes them from the source tree it was built from.
#include <string>

namespace magicvo::cli {

// `relative` ("configs/demo.yaml") among the shipped files.
std::string shipped_file(const std::string& relative);

}  // namespace magicvo::cli
