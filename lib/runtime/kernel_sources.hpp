#pragma once
// The kernels/*.cl files, embedded at build time (cmake/EmbedKernels.cmake), by file stem.
#include <map>
#include <string>

namespace magicvo {
const std::map<std::string, std::string>& embedded_kernel_sources();
}  // namespace magicvo
