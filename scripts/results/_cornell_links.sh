# Sourced by the scripts that train or score on real Cornell images by id range (sim2real.sh, aqp_real.sh).
# cornell_links SRC DEST FIRST LAST: DEST holds links to the files of pcdFIRST..pcdLAST in SRC (a flat Cornell folder
# such as yoon-dongmin/Cornell-Dataset's), so a run can train on those images and no others.
cornell_links() {
  local src=$1 dest=$2 first=$3 last=$4 i f
  mkdir -p "$dest"
  for i in $(seq "$first" "$last"); do
    for f in "$src"/pcd"$(printf '%04d' "$i")"*; do
      [[ -e "$f" ]] || { echo "error: $src has no pcd$(printf '%04d' "$i") files" >&2; return 1; }
      ln -sfn "$(realpath "$f")" "$dest/$(basename "$f")"
    done
  done
}
