#pragma once
// Output files are never half-written: contents go to a temporary file in the same directory,
// which is flushed and then renamed over the destination (rename is atomic on POSIX). Several
// files that belong together (a run's timeseries.csv and summary.json) are replaced as a set:
// afterwards either all hold the new contents or all still hold the old ones.
//
// Failures of the environment (a directory that cannot be written, a full disk, a destination
// that is a directory) throw RunFailure naming the destination: they are not the input's
// fault. Bad *input* paths (read_file) throw InputError.
//
// Interruption: while a temporary exists, SIGINT, SIGTERM and SIGHUP remove it before the
// process dies. The first write installs a handler for each of these signals whose disposition
// is still the default (an application's own handler or SIG_IGN is left alone); the handler
// unlinks the temporaries in flight, restores the default disposition and re-raises, so the
// process still ends "killed by signal" as it would have. An application with its own handler
// can call remove_temporaries_in_flight() from it (async-signal-safe).
#include <cstddef>
#include <filesystem>
#include <span>
#include <string>
#include <string_view>

namespace perron {

// Writes `contents` to `path` atomically. On failure the destination is untouched and the
// temporary removed. The temporary is `<path>.tmp-<pid>`, so two threads of one process must
// not write the same path at once. The data is fsync'ed before the rename; an existing file's
// permission bits are kept. Throws RunFailure(path).
void write_file_atomic(const std::filesystem::path& path, std::string_view contents);

// `contents` is a view: keep the text it points to alive until write_files_atomic returns (bind
// the strings to named variables first; a view of a temporary dangles and writes garbage).
struct OutputFile {
  std::filesystem::path path;
  std::string_view contents;
};

// Replaces every file of `files` (distinct paths) so that they always match: all temporaries are
// written and flushed first; then each existing destination gets a hard-linked backup
// `<path>.old-<pid>` and the temporaries are renamed into place with SIGINT/SIGTERM/SIGHUP
// blocked; when a rename fails, the files already replaced get their previous contents back
// (or are removed if they did not exist) and RunFailure names the file that failed. The only
// window in which a reader can see a mixed set is between the renames of a successful commit
// (a few system calls); only SIGKILL or a power loss inside it leaves the set mixed.
void write_files_atomic(std::span<const OutputFile> files);

// Unlinks every temporary file of write_file_atomic / write_files_atomic that is currently
// being written. Async-signal-safe (only atomics and unlink()). At most kMaxTemporariesInFlight
// temporaries (over all threads) are tracked; further ones are written but not cleaned up by a
// signal.
inline constexpr std::size_t kMaxTemporariesInFlight = 32;
void remove_temporaries_in_flight() noexcept;

// Inputs larger than this are refused (line numbers in error messages are `int`, and a graph
// of 2 GiB of text is far beyond what the library's dense or sparse paths are used for).
inline constexpr std::size_t kMaxInputBytes = (std::size_t{1} << 31) - 1;

// Reads a whole file; throws InputError(path) when it cannot be read (missing, a directory, a
// device or socket — /dev/zero is not a graph —, unreadable, more than `max_bytes`, or more
// than the memory available). Works for files whose size is not known in advance (pipes,
// /proc), reading at most `max_bytes` from them.
std::string read_file(const std::filesystem::path& path, std::size_t max_bytes = kMaxInputBytes);

}  // namespace perron
