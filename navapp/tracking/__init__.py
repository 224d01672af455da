"""navapp.tracking"""
