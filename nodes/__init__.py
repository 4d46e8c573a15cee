"""The built-in node library of rigraph.

Importing this package registers every built-in node type; rigraph finds it through the
``rigraph.nodes`` entry point, exactly as it finds a third party's library.
"""
