"""navapp.robot"""
