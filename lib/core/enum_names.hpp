#pragma once
// Every option with a fixed set of values is an enum with one table of names beside it, found by
// argument-dependent lookup:
//   enum class ClipScope { kLstm, kAll };
//   inline constexpr EnumNames<ClipScope, 2> kClipScopeNames{{{ClipScope::kLstm, "lstm"}, {ClipScope::kAll, "all"}}};
//   constexpr const auto& enum_names(ClipScope) { return kClipScopeNames; }
// The config reader, the environment variables, the checkpoints' stored configuration and the
// messages all read and write through name_of and enum_from_name, so a value is spelt in one place.
#include <array>
#include <cstddef>
#include <optional>
#include <string>
#include <string_view>

#include "core/error.hpp"

namespace magicvo {

template <typename E>
struct EnumName {
  E value;
  const char* name;
};

template <typename E, size_t N>
using EnumNames = std::array<EnumName<E>, N>;

template <typename E>
const char* name_of(E value) {
  for (const auto& entry : enum_names(E{}))
    if (entry.value == value) return entry.name;
  return "?";  // not reached: every enumerator has a name (tests/test_model.cpp checks each table)
}

template <typename E>
std::optional<E> enum_from_name(std::string_view name) {
  for (const auto& entry : enum_names(E{}))
    if (name == entry.name) return entry.value;
  return std::nullopt;
}

// "a, b or c", for messages.
template <typename E>
std::string enum_choices() {
  const auto& names = enum_names(E{});
  std::string text;
  for (size_t i = 0; i < names.size(); ++i)
    text += std::string(i == 0 ? "" : i + 1 == names.size() ? " or " : ", ") + names[i].name;
  return text;
}

// The value named `name`, else an error naming `what` (a key, a variable, an option) and the choices.
template <typename E>
E parse_enum(std::string_view name, const std::string& what) {
  if (const auto value = enum_from_name<E>(name)) return *value;
  fail("{} is '{}': use {}", what, name, enum_choices<E>());
}

}  // namespace magicvo
