"""Qt widgets without a step of their own: image and editor views, clip browser, help overlay, export dialog."""
