#pragma once
// Output files are never half-written: contents go to a temporary file in the same directory,
// which is flushed and then renamed over the destination (rename is atomic on POSIX).
#include <filesystem>
#include <string>
#include <string_view>

namespace perron {

// Throws InputError(path) when the directory is missing/unwritable or the write fails; on
// failure the destination is untouched and the temporary file removed. The temporary is
// `<path>.tmp-<pid>`, so two threads of one process must not write the same path at once.
// The data is fsync'ed before the rename; an existing file's permission bits are kept.
void write_file_atomic(const std::filesystem::path& path, std::string_view contents);

// Reads a whole file; throws InputError(path) when it cannot be read (missing, a directory,
// unreadable). Works for files whose size is not known in advance (pipes, /proc).
std::string read_file(const std::filesystem::path& path);

}  // namespace perron
