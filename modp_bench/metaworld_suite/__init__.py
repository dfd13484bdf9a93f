"""MetaWorld MT21, the paper's standard cross-embodiment setting (Table 1): tasks, demonstrations, the env
adapter, the run glue and the Table-1 report. See docs/metaworld.md."""
