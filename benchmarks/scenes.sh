# Sourced by the benchmark scripts: `scene_store val|holdout|test` sets S (the store of those
# scenes) and other (--other-scenes where they are not the test split), collecting the
# validation or held-out store first if it is missing (about 5 min each).
scene_store() {
  case $1 in
    val|holdout) S=data/cpu_$1; other=(--other-scenes)
                 [ -f "$S/manifest.json" ] || interactron collect -c "configs/cpu_$1.yaml" ;;
    test) S=data/cpu; other=() ;;
    *) echo "scenes: val, holdout or test, not '$1'" >&2; exit 2 ;;
  esac
}
