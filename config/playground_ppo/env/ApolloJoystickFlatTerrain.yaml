# @package _global_
env:
  name: ApolloJoystickFlatTerrain
