from hdmap.cli import app

app()
