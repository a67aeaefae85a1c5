#!/usr/bin/env bash
# The device tool copies the working tree (tracked and untracked-but-not-ignored files, plus `carry`) and
# refuses more than 64 MiB. Long's two base-size bases (5.2 M parameters, about 18 MB each) and the MuJoCo
# wheels (.whl, 18 MB) together pass that, and calibration calls do not need the shipped bases. This takes
# the largest base folders, and the measurement records under docs/ (over 20 MB, which no device command reads),
# out of the index and hides them from git (they stay on disk), and puts them back.
#
#   scripts/gpu/slim_tree.sh off      # before device calls: untrack and ignore folders over 8 MB
#   scripts/gpu/slim_tree.sh on       # after: track them again (commit with explicit paths meanwhile)
set -eu
cd "$(git rev-parse --show-toplevel)"
exclude=.git/info/exclude
list=.git/slim_tree.list  # the folders this script untracked (gitignore has no end-of-line comments)
case ${1:-} in
  off)
    for d in bases/*/ docs/measurements/; do
      d=${d%/}
      if (( $(du -sm "$d" | cut -f1) > 8 )) && git ls-files --error-unmatch "$d" >/dev/null 2>&1; then
        git rm -r -q --cached "$d"
        echo "/$d/" >> "$exclude"
        echo "$d" >> "$list"
        echo "untracked $d ($(du -sh "$d" | cut -f1))"
      fi
    done
    echo "tree now $(git ls-files -z | du -cb --files0-from=- | tail -1 | cut -f1) bytes tracked";;
  on)
    [[ -f $list ]] || { echo "nothing to track again"; exit 0; }
    while read -r d; do
      grep -vxF "/$d/" "$exclude" > "$exclude.tmp" || true
      mv "$exclude.tmp" "$exclude"
      git add "$d" && echo "tracked $d again"
    done < "$list"
    rm "$list";;
  *)
    echo "usage: $0 off|on" >&2; exit 2;;
esac
