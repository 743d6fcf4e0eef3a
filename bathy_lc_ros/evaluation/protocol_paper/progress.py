"""Optional tqdm progress bars of the paper protocol's long loops."""
from __future__ import annotations


def progress_bar(it, total: int, desc: str, enabled: bool):
    """``it`` wrapped in a tqdm bar when ``enabled``, else ``it`` itself."""
    if not enabled:
        return it
    from tqdm import tqdm
    return tqdm(it, total=total, desc=desc, dynamic_ncols=True, leave=False)
