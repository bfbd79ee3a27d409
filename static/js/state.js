// What the page knows, by who owns it. Each view keeps its own working state in its own
// module (the launch form its stages, the curves their points and streams, ...); only what
// several views read lives here.

// From the server once at start: the library's own definitions, never copied here.
export const catalog = {
  schema: null, // ExperimentConfig JSON schema (/api/config/schema)
  tasks: {}, // name -> TaskOut (/api/tasks)
  presets: [], // PresetOut[] (/api/presets)
  kinds: {}, // event class -> SSE event name (/api/events/kinds), e.g. kinds.EpisodeEnd
  streamEnd: "end", // the stream's closing event (/api/events/kinds)
};

// Who the page is to the server.
export const session = { token: null };

// What the user is looking at.
export const dash = {
  runs: [], // RunOut[] of the last poll
  plotted: new Set(), // run ids overlaid in the curves
  plotChosen: false, // the user (or the address) chose the ticks: none is added for them
  current: null, // run id inspected (rollout, surfaces)
  colors: {}, // run id -> colour
  tab: null,
  firstPoll: true,
  curves: { x: "episode", log: false, ema: 0, window: 1 }, // the curves' view (issue 41 §5)
};
