"""The templates shipped with slipgen (one file each; see slipgen.model.Template)."""
