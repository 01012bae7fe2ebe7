#include "trainers/cli/shipped_files.hpp"

#include <filesystem>
#include <system_error>

namespace magicvo::cli {

namespace fs = std::filesystem;

std::string shipped_file(const std::string& relative) {
  std::error_code error;
  const fs::path program = fs::read_symlink("/proc/self/exe", error);
  const fs::path source = fs::path(MAGICVO_SOURCE_DIR) / relative;
  if (program.empty() || program.parent_path() == fs::weakly_canonical(MAGICVO_BUILD_DIR, error)) return source.string();
  const fs::path installed = (program.parent_path() / MAGICVO_SHIPPED_FROM_BIN / relative).lexically_normal();
  // Outside its build folder: the installed file, or where there is none (a build folder copied
  // elsewhere) the source tree's, if that is there.
  if (!fs::exists(installed, error) && fs::exists(source, error)) return source.string();
  return installed.string();
}

}  // namespace magicvo::cli
