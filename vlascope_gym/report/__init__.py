"""Reports of `vlascope evaluate`: Markdown and JSON tables and PNG plots."""
