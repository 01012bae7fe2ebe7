#include "trainers/cli/shipped_files.hpp"

#include <filesystem>
#include <system_error>

namespace magicvo::cli {

namespace fs = std::filesystem;

std::string shipped_file(const std::string& relative) {
  std::error_code error;
  const fs::path program = fs::read_symlink("/proc/self/exe", error);
  const fs::path build = fs::weakly_canonical(MAGICVO_BUILD_DIR, error);
  if (program.empty() || program.parent_path() == build) return (fs::path(MAGICVO_SOURCE_DIR) / relative).string();
  return (program.parent_path() / MAGICVO_SHIPPED_FROM_BIN / relative).lexically_normal().string();
}

}  // namespace magicvo::cli
