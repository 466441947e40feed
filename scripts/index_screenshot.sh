#!/usr/bin/env bash
# The first screen of `bcpo report --all`'s index.html, as a reader at 1280 x 800 sees it in a browser:
# renders the report of DB (default results.db.example) into a temporary directory and screenshots it with
# headless Chromium (Debian: apt-get install chromium) into OUT (default docs/results/index-first-screen.png).
set -euo pipefail
db=${1:-results.db.example}
out=${2:-docs/results/index-first-screen.png}
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
bcpo report --all --out "$dir/report" --db "$db" > /dev/null
chromium --headless --no-sandbox --disable-gpu --hide-scrollbars --window-size=1280,800 \
  --screenshot="$dir/shot.png" "file://$dir/report/index.html" 2> /dev/null
mv "$dir/shot.png" "$out"
echo "wrote $out"
