#pragma once
// Inputs read typed and bounded: where a file is expected it must be a regular file (a FIFO, a
// device or a folder named as a frame, a config or a ground truth would block or read without
// end), and text inputs have a size limit. Errors name the path and what was expected.
#include <cstddef>
#include <string>
#include <vector>

namespace magicvo {

// Fails unless `path` (followed through links) is a regular file; `what` names it ("config").
void check_regular_input(const std::string& path, const std::string& what);
// The whole of a regular file of at most `max_bytes`.
std::string read_text_file(const std::string& path, const std::string& what, size_t max_bytes);

// The whitespace-separated fields of one line of a text file.
std::vector<std::string> tokens_of(const std::string& line);
// One field as a finite number, else an error naming the file, line and field ("f.txt:3: field 2 ...").
double parse_number(const std::string& token, const std::string& path, size_t line, size_t field);

}  // namespace magicvo
