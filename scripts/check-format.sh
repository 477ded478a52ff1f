#!/usr/bin/env bash
# Fails if any project C++ or proto source differs from clang-format's output.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
mapfile -t files < <(git ls-files --cached --others --exclude-standard \
  '*.h' '*.cc' '*.cpp' '*.proto' | grep -v '^build' || true)
if ((${#files[@]} == 0)); then
  echo "check-format: no sources"; exit 0
fi
clang-format --dry-run --Werror "${files[@]}"
echo "check-format: ${#files[@]} files clean"
