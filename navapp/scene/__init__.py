"""navapp.scene"""
