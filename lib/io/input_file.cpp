#include "io/input_file.hpp"

#include <sys/stat.h>

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <sstream>

#include "core/error.hpp"

namespace magicvo {

std::vector<std::string> tokens_of(const std::string& line) {
  std::istringstream stream(line);
  std::vector<std::string> tokens;
  for (std::string token; stream >> token;) tokens.push_back(token);
  return tokens;
}

double parse_number(const std::string& token, const std::string& path, size_t line, size_t field) {
  char* end = nullptr;
  const double value = std::strtod(token.c_str(), &end);
  if (end == token.c_str() || *end != '\0')
    fail("{}:{}: field {} is not a number: '{}'", path, line, field, token);
  if (!std::isfinite(value)) fail("{}:{}: field {} is not finite: '{}'", path, line, field, token);
  return value;
}

void check_regular_input(const std::string& path, const std::string& what) {
  struct stat info {};
  if (::stat(path.c_str(), &info) != 0) fail("{} {}: cannot read it: {}", what, path, std::strerror(errno));
  if (S_ISREG(info.st_mode)) return;
  const char* kind = S_ISDIR(info.st_mode)    ? "a folder"
                     : S_ISFIFO(info.st_mode) ? "a FIFO"
                     : S_ISCHR(info.st_mode)  ? "a character device"
                     : S_ISBLK(info.st_mode)  ? "a block device"
                     : S_ISSOCK(info.st_mode) ? "a socket"
                                              : "not a regular file";
  fail("{} {}: is {}, a regular file is needed", what, path, kind);
}

std::string read_text_file(const std::string& path, const std::string& what, size_t max_bytes) {
  check_regular_input(path, what);
  std::ifstream file(path, std::ios::binary);
  if (!file) fail("{} {}: cannot open it: {}", what, path, std::strerror(errno));
  std::string text(max_bytes + 1, '\0');
  file.read(text.data(), std::streamsize(text.size()));
  if (file.bad()) fail("{} {}: reading failed: {}", what, path, std::strerror(errno));
  text.resize(size_t(file.gcount()));
  if (text.size() > max_bytes) fail("{} {}: larger than {} KiB, the most a {} may hold", what, path, max_bytes >> 10, what);
  return text;
}

}  // namespace magicvo
