"""CLI verbs: each module registers one verb (or a group) on the ``metarobo`` parser."""
